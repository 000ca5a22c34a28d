"""JointTrajectory as serialized bytes (``nodes.cdr``): the planner's bytes are the message that
``convert.make_trajectory`` builds, and the raw readers of sim_node / controller_node get the
``Segment`` and the refusals of ``convert.read_trajectory``. No DDS needed: rclpy's own
serialization (the rmw's type support) is the reference on both sides."""

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from trpl_ros.nodes import cdr, contract, convert

NAMES = contract.joint_names()
TOPIC, ACTION = "planner/joint_trajectory", "trajectory ignored"


def _segment_args(rng, knots, dof=7, start_ns=1_000_000_000):
    times = start_ns + np.concatenate([[0], np.cumsum(rng.integers(1, 3 * 10**9, knots - 1))])
    return times, rng.standard_normal((knots, dof)), rng.standard_normal((knots, dof))


def _same_segment(a: convert.Segment, b: convert.Segment) -> None:
    assert a.episode == b.episode
    assert a.times_ns.dtype == b.times_ns.dtype == np.int64
    np.testing.assert_array_equal(a.times_ns, b.times_ns)
    np.testing.assert_array_equal(a.positions, b.positions)  # bit for bit: the same float64s
    np.testing.assert_array_equal(a.velocities, b.velocities)


# Episode tags of 9 to 13 characters and 1 to 7 joints move every later field through both
# alignments (a points section that starts at 0 or 4 mod 8, doubles after 0 or 4 bytes of padding).
@pytest.mark.parametrize("episode", [0, 7, 42, 123, 99999])
@pytest.mark.parametrize("dof", [1, 2, 3, 7])
@pytest.mark.parametrize("knots", [2, 3, 26])
def test_bytes_are_the_message_make_trajectory_builds(episode, dof, knots):
    rng = np.random.default_rng(episode * 100 + dof * 10 + knots)
    names = [f"j{i}" for i in range(dof)] if dof != 7 else list(NAMES)
    times, pos, vel = _segment_args(rng, knots, dof, start_ns=int(rng.integers(0, 10**12)))
    data = cdr.trajectory_bytes(times, pos, vel, episode, names)
    msg = convert.make_trajectory(times, pos, vel, episode, names)
    assert deserialize_message(data, JointTrajectory) == msg
    # The rmw's own bytes of the message (its buffer may run on past the payload, and it leaves
    # padding bytes undefined, so the bytes are not compared; what they say is).
    theirs = serialize_message(msg)
    assert len(theirs) >= len(data)
    _same_segment(cdr.read_trajectory_bytes(data, TOPIC, names), convert.read_trajectory(msg, TOPIC, names))
    _same_segment(cdr.read_trajectory_bytes(theirs, TOPIC, names), convert.read_trajectory(msg, TOPIC, names))


def test_the_suites_own_layout_takes_the_fast_path():
    times, pos, vel = _segment_args(np.random.default_rng(1), 26)
    msg = convert.make_trajectory(times, pos, vel, 3, NAMES)
    for data in (cdr.trajectory_bytes(times, pos, vel, 3, NAMES), serialize_message(msg)):
        _same_segment(cdr._fast_segment(data, NAMES, TOPIC, ACTION), convert.read_trajectory(msg, TOPIC, NAMES))


def _message(rng, knots=4, names=NAMES, frame="episode:5"):
    times, pos, vel = _segment_args(rng, knots, len(names))
    msg = convert.make_trajectory(times, pos, vel, 0, names)
    msg.header.frame_id = frame
    return msg


def _with_accelerations(msg):
    msg.points[1].accelerations = [0.5] * len(msg.joint_names)
    return msg


def _reordered(msg):
    order = [6, 0, 1, 2, 3, 4, 5]
    msg.joint_names = [msg.joint_names[i] for i in order]
    for p in msg.points:
        p.positions = [p.positions[i] for i in order]
        p.velocities = [p.velocities[i] for i in order]
    return msg


def _nan(msg):
    msg.points[2].velocities = [0.0, float("nan"), 0, 0, 0, 0, 0]
    return msg


def _short(msg):
    msg.points[1].positions = [0.0] * 6
    return msg


def _backwards(msg):
    msg.points[2].time_from_start = msg.points[1].time_from_start
    return msg


def _one_point(msg):
    msg.points = msg.points[:1]
    return msg


def _unknown_joint(msg):
    msg.joint_names = ["elbow"] + list(msg.joint_names[1:])
    return msg


def _bad_frame(msg):
    msg.header.frame_id = "map"
    return msg


def _nonzero_start(msg):
    msg.points[0].time_from_start.nanosec = 5
    return msg


@pytest.mark.parametrize("change, fast", [
    (_with_accelerations, False), (_reordered, False), (_nan, False), (_short, False), (_backwards, False),
    (_one_point, False), (_unknown_joint, False), (_bad_frame, True), (_nonzero_start, False),
])
def test_every_other_message_gets_read_trajectorys_answer(change, fast):
    """A message outside the fast path's layout goes through rclpy and read_trajectory: the same
    Segment, or the same one-line refusal (the fast path refuses a bad episode tag itself)."""
    msg = change(_message(np.random.default_rng(3)))
    data = serialize_message(msg)
    if not fast:
        with pytest.raises(cdr._Unusual):
            cdr._fast_segment(data, NAMES, TOPIC, ACTION)
    try:
        expected = convert.read_trajectory(msg, TOPIC, NAMES)
    except convert.Rejected as err:
        with pytest.raises(convert.Rejected) as got:
            cdr.read_trajectory_bytes(data, TOPIC, NAMES)
        assert str(got.value) == str(err)
        assert "\n" not in str(err)
    else:
        _same_segment(cdr.read_trajectory_bytes(data, TOPIC, NAMES), expected)


@pytest.mark.parametrize("cut", [0, 3, 4, 40, 200, -1])
def test_truncated_or_foreign_bytes_are_one_line_refusals(cut):
    times, pos, vel = _segment_args(np.random.default_rng(4), 26)
    data = cdr.trajectory_bytes(times, pos, vel, 3, NAMES)
    bad = data[:cut] if cut >= 0 else b"\x01\x00\x00\x00" + data[4:]  # big-endian flag: not ours
    try:
        seg = cdr.read_trajectory_bytes(bad, TOPIC, NAMES)
    except convert.Rejected as err:
        assert str(err).startswith(f"{TOPIC}: ") and str(err).endswith(ACTION) and "\n" not in str(err)
    else:  # rclpy may still make sense of it (e.g. a byte order it understands): then read_trajectory did
        assert seg.positions.shape == (len(seg.times_ns), 7)


def test_bad_encoder_input_is_refused():
    times, pos, vel = _segment_args(np.random.default_rng(5), 3)
    with pytest.raises(ValueError, match="positions/velocities"):
        cdr.trajectory_bytes(times, pos[:, :6], vel, 0, NAMES)
    with pytest.raises(ValueError, match="t_ns"):
        cdr.trajectory_bytes(times - times[0] - 1, pos, vel, 0, NAMES)
    with pytest.raises(ValueError, match="d_ns"):
        cdr.trajectory_bytes(times[::-1], pos, vel, 0, NAMES)
    with pytest.raises(ValueError, match="at least one joint"):
        cdr.trajectory_bytes(times, pos[:, :0], vel[:, :0], 0, [])


def test_an_empty_point_list_message_is_refused_like_read_trajectory():
    msg = JointTrajectory(joint_names=list(NAMES), points=[JointTrajectoryPoint()])
    msg.header.frame_id = "episode:1"
    with pytest.raises(convert.Rejected, match="at least 2 trajectory points"):
        cdr.read_trajectory_bytes(serialize_message(msg), TOPIC, NAMES)


def test_a_knot_count_the_bytes_cannot_hold_is_refused_at_once():
    """A patched count (up to 2^32 - 1) must not make the reader build a layout for it."""
    import time

    times, pos, vel = _segment_args(np.random.default_rng(6), 2)
    data = bytearray(cdr.trajectory_bytes(times, pos, vel, 3, NAMES))
    # The points' count is the uint32 right before the first point, which starts at the first
    # positions count (7) after the joint names.
    at = 4 + len(cdr._names_block(tuple(NAMES))) + data[4:].index(cdr._names_block(tuple(NAMES)))
    at += -(at - 4) % 4
    assert int.from_bytes(data[at:at + 4], "little") == 2
    for count in (300_000, 2**32 - 1):
        data[at:at + 4] = count.to_bytes(4, "little")
        t0 = time.perf_counter()
        with pytest.raises(convert.Rejected, match="not a JointTrajectory"):
            cdr.read_trajectory_bytes(bytes(data), TOPIC, NAMES)
        assert time.perf_counter() - t0 < 1.0


def test_a_frame_id_with_a_nul_is_read_as_rclpy_reads_it():
    msg = _message(np.random.default_rng(7), frame="episode:3")
    data = bytearray(serialize_message(msg))
    at = data.index(b"episode:3") + len("episode:3")
    assert data[at] == 0
    data[4 + 8:4 + 12] = (len("episode:3") + 3).to_bytes(4, "little")  # the string's length, NUL inside
    data[at + 1:at + 3] = b"x\x00"
    with pytest.raises(cdr._Unusual):
        cdr._fast_segment(bytes(data), NAMES, TOPIC, ACTION)
    seg = cdr.read_trajectory_bytes(bytes(data), TOPIC, NAMES)  # rclpy: "episode:3", as before
    _same_segment(seg, convert.read_trajectory(msg, TOPIC, NAMES))

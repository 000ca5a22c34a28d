"""Message <-> array conversion and validation (no DDS needed: messages are plain Python objects)."""

import numpy as np
import pytest
from sensor_msgs.msg import JointState

from trpl_ros.nodes import contract, convert

NAMES = contract.joint_names()


def test_contract_loads_every_schema_and_types_import():
    eps = contract.load_contract()
    for name in ("clock", "joint_states", "joint_commands", "effort_controller/commands",
                 "planner/joint_trajectory", "task/observation", "task/reward", "learner/episodes",
                 "learner/policy", "learner/metrics", "sim/reset", "sim/pause", "sim/step"):
        assert name in eps
        assert eps[name].msg_class().__name__ == eps[name].type.split("/")[-1]
    assert NAMES == tuple(f"panda_joint{i}" for i in range(1, 8))
    assert eps["learner/policy"].qos.durability == "transient_local"


def test_contract_rejects_bad_schema(tmp_path):
    (tmp_path / "a.yaml").write_text("name: x\nkind: topic\ntype: std_msgs/String\n")
    with pytest.raises(ValueError, match="package/msg/Name"):
        contract.load_contract(str(tmp_path))


def test_stamp_round_trip_is_exact_integer_ns():
    for t_ns in (0, 1, 999_999_999, 1_000_000_000, 123_456_789_012_345):
        assert convert.stamp_to_ns(convert.ns_to_stamp(t_ns)) == t_ns
    with pytest.raises(ValueError, match="t_ns"):
        convert.ns_to_stamp(-1)


def _state(names, effort, frame="episode:2", sec=1, nanosec=5):
    msg = JointState(name=list(names), effort=list(effort))
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    return msg


def test_reordered_joint_names_are_put_in_contract_order():
    perm = [3, 0, 6, 1, 5, 2, 4]
    values = np.arange(7.0) * 1.5
    msg = _state([NAMES[i] for i in perm], values[perm])
    s = convert.read_joint_state(msg, "joint_commands", NAMES, fields=("effort",))
    np.testing.assert_array_equal(s.effort, values)
    assert (s.stamp_ns, s.episode) == (1_000_000_005, 2)


@pytest.mark.parametrize("names,effort,frame,match", [
    (NAMES, [0.0] * 6, "episode:0", r"joint_commands: expected 7 efforts for panda_joint1\.\.7, got 6; command ignored"),
    (NAMES, [0.0] * 6 + [float("nan")], "episode:0", r"non-finite efforts \(NaN/inf\) for \['panda_joint7'\]"),
    (NAMES, [0.0] * 6 + [float("inf")], "episode:0", r"non-finite efforts"),
    (NAMES[:6] + ("finger",), [0.0] * 7, "episode:0", r"unknown \['finger'\] and missing \['panda_joint7'\]"),
    (NAMES[:6] + (NAMES[0],), [0.0] * 7, "episode:0", r"duplicate joint names \['panda_joint1'\]"),
    (NAMES, [0.0] * 7, "world", r"expected header.frame_id 'episode:<n>', got 'world'"),
])
def test_bad_joint_messages_give_one_clear_line(names, effort, frame, match):
    with pytest.raises(convert.Rejected, match=match):
        convert.read_joint_state(_state(names, effort, frame), "joint_commands", NAMES, fields=("effort",),
                                 action="command ignored")


def test_trajectory_round_trip_exact_and_validation():
    times = np.array([20_000_000, 30_000_000, 40_000_000], dtype=np.int64)
    pos = np.random.default_rng(0).normal(size=(3, 7))
    vel = np.random.default_rng(1).normal(size=(3, 7))
    msg = convert.make_trajectory(times, pos, vel, 4, NAMES)
    seg = convert.read_trajectory(msg, "planner/joint_trajectory", NAMES)
    np.testing.assert_array_equal(seg.times_ns, times)
    np.testing.assert_array_equal(seg.positions, pos)
    np.testing.assert_array_equal(seg.velocities, vel)
    assert seg.episode == 4
    msg.points[2].time_from_start = msg.points[1].time_from_start
    with pytest.raises(convert.Rejected, match="increase strictly"):
        convert.read_trajectory(msg, "planner/joint_trajectory", NAMES)
    msg = convert.make_trajectory(times, pos, vel, 4, NAMES)
    msg.points[1].velocities = [0.0] * 5
    with pytest.raises(convert.Rejected, match="expected 7 velocities at point 1"):
        convert.read_trajectory(msg, "planner/joint_trajectory", NAMES)


def test_trajectory_read_after_the_wire_reorders_and_names_the_bad_point():
    # What a subscriber holds: the deserialized message (array('d') fields), names permuted.
    from rclpy.serialization import deserialize_message, serialize_message
    from trajectory_msgs.msg import JointTrajectory

    perm = [3, 0, 6, 1, 5, 2, 4]
    times = np.arange(26, dtype=np.int64) * 10_000_000 + 7
    pos = np.random.default_rng(2).normal(size=(26, 7))
    vel = np.random.default_rng(3).normal(size=(26, 7))
    sent = convert.make_trajectory(times, pos[:, perm], vel[:, perm], 1, [NAMES[i] for i in perm])
    msg = deserialize_message(serialize_message(sent), JointTrajectory)
    seg = convert.read_trajectory(msg, "planner/joint_trajectory", NAMES)
    np.testing.assert_array_equal(seg.positions, pos)
    np.testing.assert_array_equal(seg.velocities, vel)
    assert seg.positions.flags.writeable and seg.velocities.flags.c_contiguous
    msg.points[17].positions[4] = float("nan")  # sent column 4 = panda_joint6 (perm[4] = 5)
    with pytest.raises(convert.Rejected, match=r"non-finite positions at point 17 \(NaN/inf\) for \['panda_joint6'\]"):
        convert.read_trajectory(msg, "planner/joint_trajectory", NAMES)


def test_tagged_array_and_stamp_order():
    msg = convert.make_tagged_array("episode:3/step:12", [1.0, 2.0])
    assert convert.read_tagged_array(msg, "task/reward", "ignored", size=2)[:2] == (3, 12)
    with pytest.raises(convert.Rejected, match="expected 6 values, got 2"):
        convert.read_tagged_array(msg, "task/reward", "ignored", size=6)
    order = convert.StampOrder()
    order.check(0, 10, "t", "x")
    order.check(0, 20, "t", "x")
    order.check(1, 0, "t", "x")
    with pytest.raises(convert.Rejected, match="stamp out of order"):
        order.check(1, 0, "t", "x")
    with pytest.raises(convert.Rejected, match="stamp out of order"):
        order.check(0, 30, "t", "x")


def test_throttled_log_holds_back_repeats():
    lines = []
    log = convert.ThrottledLog(lines.append, period_s=60.0)
    assert log("k", "a") and not log("k", "a") and log("j", "b")
    assert lines == ["a", "b"] and log.suppressed == {"k": 1}


def test_throttled_logs_of_two_severities_share_one_rclpy_logger():
    """rclpy refuses a second severity at one call site ("Logger severity cannot be changed between
    calls"): sim_node's info and warning ThrottledLogs on the node's logger once killed it."""
    from rclpy.logging import get_logger
    logger = get_logger("throttled_log_test")
    info, warn, error = (convert.ThrottledLog(fn) for fn in (logger.info, logger.warning, logger.error))
    assert info("applied") and warn("refused") and error("diverged") and info("applied again")


@pytest.mark.parametrize("tag", ["episode:²", "episode:١", "episode:-1", "episode:", "episode:1e3", "episode: 1"])
def test_episode_and_step_labels_take_ascii_digits_only(tag):
    """'²'.isdigit() is True but int('²') raises: such a label once escaped as a plain ValueError
    (not Rejected) from every subscriber's callback and stopped the node (found by the fuzz test)."""
    with pytest.raises(convert.Rejected, match="expected header.frame_id"):
        convert.parse_episode(tag, "t", "x")
    with pytest.raises(convert.Rejected):
        convert.parse_step_label(f"episode:1/step:{tag[8:]}", "t", "x")
    assert convert.parse_step_label("episode:12/step:3", "t", "x") == (12, 3)


def test_observation_layout_is_checked_whole():
    """[k, obs_dim, obs..., context...]: a negative, fractional or too large obs_dim, or k not
    the label's step, is refused. goal_switch_node once sliced data[2:2 + obs_dim] unchecked, so
    obs_dim -3 or 10**9 passed a 31-value message as a box-pushing observation (fuzz test)."""
    def msg(data, label="episode:2/step:5"):
        return convert.make_tagged_array(label, data)

    ep, k, obs, ctx = convert.read_observation(msg([5, 2, 0.1, 0.2, 7.0]), "task/observation", "x")
    assert (ep, k, obs.tolist(), ctx.tolist()) == (2, 5, [0.1, 0.2], [7.0])
    assert convert.read_observation(msg([5, 0]), "t", "x")[2].size == 0
    for bad in ([5, -1, 1, 2, 3], [5, 1.5, 1, 2, 3], [5, 4, 1, 2, 3], [5, 1e9, 1, 2], [4, 1, 1, 2], [5]):
        with pytest.raises(convert.Rejected, match="task/observation"):
            convert.read_observation(msg(bad), "task/observation", "x")


def test_joint_messages_stamped_before_zero_or_off_canonical_are_refused():
    """A new episode's state stamped at -1 s once went through read_joint_state, and a
    controller_node without require_trajectory answered it: ns_to_stamp(-1e9) raised ValueError
    out of the callback and stopped the node (fuzz test)."""
    msg = convert.make_joint_state(0, 1, NAMES, np.zeros(7), np.zeros(7))
    for sec, nsec in ((-1, 0), (-1, 999_999_999), (0, 1_000_000_000)):
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec
        with pytest.raises(convert.Rejected, match="header.stamp"):
            convert.read_joint_state(msg, "joint_states", NAMES)
    msg.header.stamp.sec, msg.header.stamp.nanosec = 3, 999_999_999
    assert convert.read_joint_state(msg, "joint_states", NAMES).stamp_ns == 3_999_999_999


def test_reused_joint_state_serializes_as_a_fresh_one():
    """JointStateOut refills one message per step: each fill must serialize to the bytes of the
    make_joint_state message of the same arguments, whatever the previous fill held (fields that
    were set before and are absent now, another episode, a stamp past a whole second)."""
    from rclpy.serialization import serialize_message

    rng = np.random.default_rng(3)
    out = convert.JointStateOut(NAMES)
    calls = [(999_999_999, 1, rng.normal(size=7), rng.normal(size=7), rng.normal(size=7)),
             (1_000_000_000, 1, None, None, rng.normal(size=7)),
             (2_500_000_001, 2, rng.normal(size=7), rng.normal(size=7), None),
             (0, 12, None, None, None)]
    for stamp, episode, q, qd, tau in calls:
        fresh = serialize_message(convert.make_joint_state(stamp, episode, NAMES, q, qd, tau))
        assert serialize_message(out.fill(stamp, episode, q, qd, tau)) == fresh
    with pytest.raises(ValueError, match="expected a time >= 0 ns"):
        out.fill(-1, 1)

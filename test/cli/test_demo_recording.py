"""The demo's episode record (``assemble_trace``) and its rosbag2 MCAP writer, without ROS.

The bag is read back with rosbags' own Reader and type store: every value written comes back
bit-identical, log times lay episodes end to end, and stamps are the episode's t_k.
"""

import numpy as np
import pytest

from trpl_ros.cli.recording import assemble_trace, write_bag
from trpl_ros.nodes.task_codec import REWARD

DT_NS = 10_000_000


def _tables(steps, rng, last_flags=(1.0, 0.0, 1.0, 0.0)):
    states = {k: (rng.normal(size=7), rng.normal(size=7)) for k in range(steps)}
    commands = {k: rng.normal(size=7) for k in range(steps)}
    desired = {k: (rng.normal(size=7), rng.normal(size=7)) for k in range(steps)}
    packed = {k: np.array([k, rng.normal(), 0.0, 0.0, 0.0, 0.0]) for k in range(steps)}
    packed[steps - 1][2:6] = last_flags
    rewards = {k: REWARD.unpack(data, "") for k, data in packed.items()}  # as the demo's recorder decodes them
    obs = {k: (rng.normal(size=21), np.array([0.5, 0.1, 0.3])) for k in range(steps)}
    times = np.arange(steps + 1, dtype=np.int64) * DT_NS
    segments = [(times, rng.normal(size=(steps + 1, 7)), rng.normal(size=(steps + 1, 7)))]
    return states, commands, desired, rewards, obs, segments


def test_assemble_trace_keeps_every_step_in_order_and_reads_the_final_flags():
    rng = np.random.default_rng(0)
    states, commands, desired, rewards, obs, segments = _tables(6, rng)
    tr = assemble_trace("/env0", 3, DT_NS, states, commands, desired, rewards, obs, segments, -1.5, steps=6)
    assert tr.steps == 6 and tr.index == 3 and tr.success and not tr.diverged
    np.testing.assert_array_equal(tr.q[4], states[4][0])
    np.testing.assert_array_equal(tr.tau[5], commands[5])
    np.testing.assert_array_equal(tr.rewards, [rewards[k].reward for k in range(6)])
    np.testing.assert_array_equal(tr.times_ns, np.arange(6) * DT_NS)


def test_assemble_trace_rejects_missing_steps_and_an_unfinished_episode():
    rng = np.random.default_rng(1)
    states, commands, desired, rewards, obs, segments = _tables(6, rng)
    del commands[2]
    with pytest.raises(ValueError, match=r"joint_commands: steps \[2\] of 6 missing"):
        assemble_trace("/", 0, DT_NS, states, commands, desired, rewards, obs, segments, 0.0, steps=6)
    states, commands, desired, rewards, obs, segments = _tables(6, rng, last_flags=(0.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="does not end the episode"):
        assemble_trace("/", 0, DT_NS, states, commands, desired, rewards, obs, segments, 0.0, steps=6)


def test_bag_round_trip_is_exact_with_episodes_end_to_end(tmp_path):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    rng = np.random.default_rng(2)
    traces = [assemble_trace("/", i, DT_NS, *_tables(5, rng), float(i), steps=5) for i in range(2)]
    tips = [rng.normal(size=(6, 3)) for _ in traces]
    mcap = write_bag(tmp_path / "bag", traces, rod_tips=tips)
    assert mcap.read_bytes()[:8] == b"\x89MCAP0\r\n"
    with pytest.raises(ValueError, match="path"):
        write_bag(tmp_path / "bag", traces)
    store = get_typestore(Stores.ROS2_JAZZY)
    states, tip_msgs = [], []
    with Reader(tmp_path / "bag") as reader:
        assert "storage_identifier: mcap" in (tmp_path / "bag" / "metadata.yaml").read_text()
        for conn, log_ns, raw in reader.messages():
            msg = store.deserialize_cdr(raw, conn.msgtype)
            if conn.topic == "/joint_states":
                states.append((log_ns, msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec,
                               msg.header.frame_id, msg.position, msg.effort))
            if conn.topic == "/demo/rod_tip":
                tip_msgs.append(msg.point)
    assert len(states) == 10 and len(tip_msgs) == 12
    for e, trace in enumerate(traces):
        for k in range(5):
            log_ns, stamp_ns, frame, position, effort = states[5 * e + k]
            assert stamp_ns == k * DT_NS and frame == f"episode:{e}"
            assert log_ns == e * 6 * DT_NS + k * DT_NS  # episode e starts after e * (T + 1) periods
            np.testing.assert_array_equal(position, trace.q[k])
            np.testing.assert_array_equal(effort, trace.tau[k - 1] if k else np.zeros(7))
    assert [tip_msgs[-1].x, tip_msgs[-1].y, tip_msgs[-1].z] == tips[1][-1].tolist()


def test_the_bag_carries_the_robot_for_viewers(tmp_path):
    """Issue 18 item 3: robot_description (the URDF, transient_local), tf_static once, tf every
    step; chaining the recorded transforms world -> rod_tip gives the rod tip Pinocchio computes
    from the MJCF at the recorded joint positions (1e-9); the markers follow goal, box and tip."""
    import pinocchio
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    from trpl_ros.robot.kinematics import load_pinocchio_model, rod_tip_position
    from trpl_ros.robot.panda import HOME_Q
    from trpl_ros.robot.urdf import panda_urdf

    rng = np.random.default_rng(3)
    states, commands, desired, rewards, obs, segments = _tables(5, rng)
    for k in states:  # joint positions the arm can take
        states[k] = (HOME_Q + rng.uniform(-0.3, 0.3, 7), states[k][1])
    trace = assemble_trace("/", 0, DT_NS, states, commands, desired, rewards, obs, segments, -1.0, steps=5)
    goal = np.tile([0.5, -0.1, 0.0], (5, 1))
    goal_quat = np.tile([0.0, 0.0, 0.0, 1.0], (5, 1))
    box = np.tile([0.4, 0.3, 0.0, 1.0, 0.0, 0.0, 0.0], (6, 1))
    write_bag(tmp_path / "bag", [trace], goals=[goal], goal_quats=[goal_quat], boxes=[box])
    store = get_typestore(Stores.ROS2_JAZZY)
    got: dict[str, list] = {}
    with Reader(tmp_path / "bag") as reader:
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
        for conn, _, raw in reader.messages():
            got.setdefault(conn.topic, []).append(store.deserialize_cdr(raw, conn.msgtype))
    assert [m.data for m in got["/robot_description"]] == [panda_urdf()]
    assert "TRANSIENT_LOCAL" in str(qos["/robot_description"]) and "TRANSIENT_LOCAL" in str(qos["/tf_static"])
    assert len(got["/tf_static"]) == 1 and len(got["/tf"]) == 5 and len(got["/demo/markers"]) == 5
    static = got["/tf_static"][0].transforms
    assert {(t.header.frame_id, t.child_frame_id) for t in static} == {
        ("world", "panda_link0"), ("panda_link7", "rod"), ("rod", "rod_tip")}
    pin_model = load_pinocchio_model()
    pin_data = pin_model.createData()
    for k, tf in enumerate(got["/tf"]):
        assert len(tf.transforms) == 7 and tf.transforms[0].header.stamp.nanosec == k * DT_NS
        edges = {t.child_frame_id: t for t in [*static, *tf.transforms]}
        pose, frame = pinocchio.SE3.Identity(), "rod_tip"
        while frame != "world":
            t = edges[frame]
            r, v = t.transform.rotation, t.transform.translation
            step = pinocchio.SE3(pinocchio.Quaternion(r.w, r.x, r.y, r.z).toRotationMatrix(), np.array([v.x, v.y, v.z]))
            pose, frame = step * pose, t.header.frame_id
        np.testing.assert_allclose(pose.translation, rod_tip_position(pin_model, pin_data, trace.q[k]), atol=1e-9)
    markers = {m.ns: m for m in got["/demo/markers"][0].markers}
    assert set(markers) == {"goal", "box"}
    assert (markers["goal"].pose.position.x, markers["goal"].pose.orientation.z) == (0.5, 1.0)
    assert (markers["box"].pose.position.y, markers["box"].color.r) == (0.3, np.float32(0.8))

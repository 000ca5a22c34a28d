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

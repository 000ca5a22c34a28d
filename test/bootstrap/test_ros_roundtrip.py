"""A real rclpy round trip between two processes over DDS (loopback namespace)."""

import time

import pytest

pytestmark = pytest.mark.ros


def test_jointstate_round_trip_between_processes(spawn, python, repo_root, ros_env):
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    echo = spawn("echo", python, str(repo_root / "test/bootstrap/echo_node.py"))
    assert echo.wait_for_log("echo ready", 20.0), echo.log()

    rclpy.init()
    try:
        node = Node("rt_probe")
        received = []
        node.create_subscription(JointState, "/rt/out", received.append, 10)
        pub = node.create_publisher(JointState, "/rt/in", 10)
        names = [f"panda_joint{i}" for i in range(1, 8)]
        deadline = time.monotonic() + 20.0
        seq = 0
        while time.monotonic() < deadline and len(received) < 5:
            msg = JointState()
            msg.header.stamp.sec = seq
            msg.name = names
            msg.position = [0.1 * seq + j for j in range(7)]
            pub.publish(msg)
            seq += 1
            rclpy.spin_once(node, timeout_sec=0.05)
        assert len(received) >= 5, f"only {len(received)} echoes in 20 s; echo log:\n{echo.log()}"
        for out in received:
            k = out.header.stamp.sec
            assert list(out.name) == names
            assert list(out.position) == pytest.approx([2.0 * (0.1 * k + j) for j in range(7)], abs=1e-12)
        node.destroy_node()
    finally:
        rclpy.shutdown()
    assert echo.alive(), echo.log()

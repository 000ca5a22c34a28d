"""A tiny rclpy node for the round-trip test: doubles the positions of /rt/in onto /rt/out."""

import rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState


class Echo(Node):
    def __init__(self):
        super().__init__("rt_echo")
        self.pub = self.create_publisher(JointState, "/rt/out", 10)
        self.create_subscription(JointState, "/rt/in", self.on_msg, 10)
        self.get_logger().info("echo ready")

    def on_msg(self, msg: JointState):
        out = JointState()
        out.header = msg.header
        out.name = list(msg.name)
        out.position = [2.0 * p for p in msg.position]
        self.pub.publish(out)


def main():
    rclpy.init()
    node = Echo()
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()

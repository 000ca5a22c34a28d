"""trpl_ros: trust-region projection layers and MP3 on a simulated Franka Panda, as ROS 2 nodes."""

__version__ = "0.1.0"

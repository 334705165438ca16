#!/usr/bin/env python3
"""A foreign controller that never answers: it declares the example's K_npm and B_nspm (so a sweep can set
them) and reads the pots, but publishes no command, as a controller stuck in its own loop would."""
from __future__ import annotations

import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState


def main() -> int:
    rclpy.init(args=sys.argv)
    node = Node("mute_controller")
    node.declare_parameter("K_npm", 200.0)
    node.declare_parameter("B_nspm", 10.0)
    node.create_subscription(JointState, "/rig/joint_pots", lambda m: None, QoSProfile(depth=10))
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())

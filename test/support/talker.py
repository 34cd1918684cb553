"""Test publisher for test_topic_tool.py: a node 'talker' with three topics.

/joint_states   sensor_msgs/JointState, reliable, volatile, --rate Hz (default 50)
/best_effort    std_msgs/Float64MultiArray, best effort, volatile, 20 Hz
/latched        std_msgs/String, reliable, transient local, published once at start

Prints READY when its entities exist; exits after --timeout seconds, on SIGTERM/SIGINT, or when
its parent process is gone.
"""
import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from robot_control.ros import env as ros_env  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument('--rate', type=float, default=50.0)
    p.add_argument('--timeout', type=float, default=120.0)
    args = p.parse_args()
    ros_env.require_loopback()

    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, String

    rclpy.init()
    node = rclpy.create_node('talker')
    parent = os.getppid()
    try:
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.VOLATILE)
        best_effort = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT,
                                 durability=DurabilityPolicy.VOLATILE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        js_pub = node.create_publisher(JointState, '/joint_states', reliable)
        be_pub = node.create_publisher(Float64MultiArray, '/best_effort', best_effort)
        latched_pub = node.create_publisher(String, '/latched', latched)
        latched_pub.publish(String(data='latched hello'))
        count = [0]

        def tick() -> None:
            count[0] += 1
            js = JointState()
            js.header.stamp = node.get_clock().now().to_msg()
            js.name = ['shoulder', 'elbow']
            js.position = [0.25, -1.5]
            js.velocity = [float(count[0]), 0.0]
            js_pub.publish(js)

        def tick_be() -> None:
            be_pub.publish(Float64MultiArray(data=[3.5, float(count[0])]))

        node.create_timer(1.0 / args.rate, tick)
        node.create_timer(0.05, tick_be)
        print('READY', flush=True)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        end = time.monotonic() + args.timeout
        while rclpy.ok() and time.monotonic() < end and os.getppid() == parent:
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())

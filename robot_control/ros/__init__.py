"""rclpy helpers shared by the nodes and the ROS client tools (env, names, QoS, messages, spin).

May import core, params, bag and results, and rclpy; not nodes or anything above.
"""

"""Run data from bags and the tracking and timing summaries computed from it.

May import core, params and bag; no rclpy.
"""

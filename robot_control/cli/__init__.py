"""The robot-control command line: thin argument parsing over studies, launch, ros and bag.

Top layer (with testing): may import any layer but testing; no rclpy of its own, and nothing
imports it.
"""

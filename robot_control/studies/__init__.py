"""Reproducible studies and reports (lecture tables, servo, robustness) and their plots.

May import everything up to launch; no direct rclpy (it runs the stack through launch).
"""

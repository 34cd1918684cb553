"""The parameter source (schema) and params-file loading, building core objects from it.

May import core only; no rclpy (node-side declaration lives in ros/node_params.py).
"""

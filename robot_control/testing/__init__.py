"""The launch-free test API: start the real stack's nodes from a plain script or pytest test.

``Stack`` runs the four nodes as processes on a private loopback domain; ``ros_stack`` is the
same as a pytest fixture. See docs/testing.md.
"""
from robot_control.testing.stack import *  # noqa: F401,F403
from robot_control.testing.stack import __all__  # noqa: F401

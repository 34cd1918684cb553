"""A user's conftest.py: the ``ros_stack`` fixture of robot_control.testing, imported so that
every test here can ask for it."""
from robot_control.testing import ros_stack  # noqa: F401

"""robot_control: model-based control of multi-link manipulators (core has no rclpy import)."""
from robot_control.core.model import RobotModel
from robot_control.core.validation import ConfigError, ModelError

__all__ = ['RobotModel', 'ModelError', 'ConfigError']
__version__ = '0.1.0'

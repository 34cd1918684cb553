"""robot_control: model-based control of multi-link manipulators, offline and over ROS 2.

The library API (docs/api.md): the model and its loading from a params file, the control
laws of control-law partitioning, the trajectories and the offline simulation. None of these
import rclpy; the ROS nodes live in robot_control.nodes and sim_bridge.
"""
from robot_control.core.laws import (
                                     LAWS,
                                     PD,
                                     CartesianComputedTorque,
                                     ComputedTorque,
                                     ControlLaw,
                                     FeedForward,
                                     Gains,
                                     PDGravity,
                                     make_law,
)
from robot_control.core.model import ChainDescription, RobotModel
from robot_control.core.simulate import SimResult, simulate
from robot_control.core.trajectory import CartesianViaPoints, JointViaPoints, Setpoint, Trajectory
from robot_control.core.validation import ConfigError, ModelError
from robot_control.params.config import (
                                     build_gains,
                                     build_law,
                                     build_model,
                                     build_trajectory,
                                     estimate_model,
                                     load_model,
                                     load_params,
)

__all__ = ['RobotModel', 'ChainDescription', 'load_params', 'load_model', 'build_model', 'estimate_model',
           'Gains', 'ControlLaw', 'PD', 'PDGravity', 'ComputedTorque', 'FeedForward',
           'CartesianComputedTorque',
           'LAWS', 'make_law', 'build_gains', 'build_law', 'Setpoint', 'Trajectory', 'JointViaPoints',
           'CartesianViaPoints', 'build_trajectory', 'simulate', 'SimResult', 'ModelError', 'ConfigError']
__version__ = '0.1.0'

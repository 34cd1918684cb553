"""robot_control: model-based control of multi-link manipulators, offline and over ROS 2.

The library API (docs/api.md): the model and its loading from a params file, the control
laws of control-law partitioning, the trajectories and the offline simulation. None of these
import rclpy; the ROS nodes live in robot_control.nodes and sim_bridge. The names load on
first use, so a process that needs none of them (the recorder, the topic tool) does not pay
for Pinocchio.
"""
from __future__ import annotations

import importlib
from typing import Any

#: name -> the module that defines it
_EXPORTS = {
    **dict.fromkeys(('LAWS', 'PD', 'CartesianComputedTorque', 'ComputedTorque', 'ControlLaw', 'FeedForward',
                     'Gains', 'PDGravity', 'make_law'), 'robot_control.core.laws'),
    **dict.fromkeys(('ChainDescription', 'RobotModel'), 'robot_control.core.model'),
    **dict.fromkeys(('SimResult', 'simulate'), 'robot_control.core.simulate'),
    **dict.fromkeys(('CartesianViaPoints', 'JointViaPoints', 'Setpoint', 'Trajectory'),
                    'robot_control.core.trajectory'),
    **dict.fromkeys(('ConfigError', 'ModelError'), 'robot_control.core.validation'),
    **dict.fromkeys(('build_gains', 'build_law', 'build_model', 'build_trajectory', 'estimate_model',
                     'load_model', 'load_params'), 'robot_control.params.config'),
}

__all__ = ['RobotModel', 'ChainDescription', 'load_params', 'load_model', 'build_model', 'estimate_model',
           'Gains', 'ControlLaw', 'PD', 'PDGravity', 'ComputedTorque', 'FeedForward',
           'CartesianComputedTorque', 'LAWS', 'make_law', 'build_gains', 'build_law', 'Setpoint',
           'Trajectory', 'JointViaPoints', 'CartesianViaPoints', 'build_trajectory', 'simulate', 'SimResult',
           'ModelError', 'ConfigError']
__version__ = '0.1.0'


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))

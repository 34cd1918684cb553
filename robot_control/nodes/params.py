"""Node parameters: declared with descriptions, read back as the core's nested mapping."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from robot_control.config import unflatten
from robot_control.validation import ConfigError

if TYPE_CHECKING:
    from rclpy.node import Node


def node_params(node: Node) -> dict[str, Any]:
    """All of a node's parameters as the nested mapping the core's config builders take."""
    flat = {name: p.value for name, p in node.get_parameters_by_prefix('').items() if name != 'use_sim_time'}
    return unflatten(flat)


def str_list(value: Any, name: str) -> list[str]:
    """A list parameter given as a string array or a comma/space separated string."""
    if value is None or value == '':
        return []
    if isinstance(value, str):
        return [v for v in value.replace(',', ' ').split() if v]
    if isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value):
        return [v.strip() for v in value if v.strip()]
    raise ConfigError(f'{name}: expected a list of strings, got {value!r}')


def declare(node: Node, name: str, default: Any, description: str) -> None:
    """Declare a node parameter with a description, unless the params file already set it."""
    from rcl_interfaces.msg import ParameterDescriptor
    if not node.has_parameter(name):
        node.declare_parameter(name, default, ParameterDescriptor(description=description))

"""Node parameters: declared from the schema (robot_control/params/schema.py) with descriptions and
ranges, checked, and read back as the core's nested mapping."""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import yaml

from robot_control.core.validation import ConfigError
from robot_control.params import schema
from robot_control.params.files import unflatten

if TYPE_CHECKING:
    from rclpy.node import Node

_SCHEMA_DEFAULT: Any = object()


def _plain(value: Any) -> Any:
    """Lists, not array.array or tuples (the schema's checks and comparisons take lists)."""
    return list(value) if isinstance(value, (tuple, list)) or type(value).__name__ == 'array' else value


def node_params(node: Node, stack_node: str | None = None,
                argv: Sequence[str] | None = None) -> dict[str, Any]:
    """All of a node's parameters as the nested mapping the core's config builders take.

    With `stack_node` (the node's name in the schema, whatever its runtime name) the
    parameters are checked first, ConfigError (one line) otherwise: a `-p` override that rcl
    dropped or that has the wrong type, a key no node of the stack declares (with a "did you
    mean" hint), and the type and range of every parameter this node reads.
    """
    raw = {name: p.value for name, p in node.get_parameters_by_prefix('').items() if name != 'use_sim_time'}
    if stack_node is not None:
        flat = {name: _plain(v) for name, v in raw.items()}
        check_overrides(flat, ros_overrides(sys.argv if argv is None else argv, node.get_name()))
        schema.check_flat(flat, schema.STACK_NODES, values_for=(stack_node,))
        if stack_node in schema.SCHEMA['robot'].nodes:
            schema.check_robot_section(unflatten(flat).get('robot'))
    return unflatten(raw)


def ros_overrides(argv: Sequence[str], node_name: str) -> dict[str, str]:
    """The `-p name:=value` / `--param` overrides of the ROS arguments that apply to this node
    (`node:name:=value` only to the node of that name), as name -> the value's text."""
    out: dict[str, str] = {}
    in_ros, args = False, list(argv)
    for i, tok in enumerate(args):
        if tok == '--ros-args':
            in_ros = True
        elif tok == '--':
            in_ros = False
        elif in_ros and tok in ('-p', '--param') and i + 1 < len(args) and ':=' in args[i + 1]:
            name, text = args[i + 1].split(':=', 1)
            if ':' in name:
                target, name = name.split(':', 1)
                if target.lstrip('/').rsplit('/', 1)[-1] != node_name:
                    continue
            out[name] = text
    return out


def _as_rcl(text: str) -> Any:
    """An override's value as rcl types it (YAML, but 1e3 is a double there, not a string)."""
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        return text

    def scalar(v: Any) -> Any:
        if isinstance(v, str):
            for kind in (int, float):
                try:
                    return kind(v)
                except ValueError:
                    pass
        return v
    return [scalar(v) for v in value] if isinstance(value, list) else scalar(value)


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return isinstance(a, bool) == isinstance(b, bool) and a == b


def check_overrides(flat: Mapping[str, Any], overrides: Mapping[str, str]) -> None:
    """Refuse a `-p` override that is unknown, of the wrong type, or that rcl did not apply:
    rcl silently keeps a params file's value when the override's type differs from it."""
    for name, text in overrides.items():
        if name == 'use_sim_time' or schema._builtin(name):
            continue
        s = schema.spec(name)
        if s is None:
            schema.check_flat({name: None})  # the unknown-key line, with its hint
            continue
        wanted = _as_rcl(text)
        where = f' (-p {name}:={text}'
        if name in flat and not _same(flat[name], wanted):
            raise ConfigError(f'{name}: expected {s.expected()}, got {text!r}{where}; rcl kept '
                              f'{flat[name]!r})')
        try:
            schema.check_value(name, flat.get(name, wanted), s)
        except ConfigError as exc:
            raise ConfigError(f'{exc}{where})') from None


def str_list(value: Any, name: str) -> list[str]:
    """A list parameter given as a string array or a comma/space separated string."""
    if value is None or value == '':
        return []
    if isinstance(value, str):
        return [v for v in value.replace(',', ' ').split() if v]
    if isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value):
        return [v.strip() for v in value if v.strip()]
    raise ConfigError(f'{name}: expected a list of strings, got {value!r}')


def _descriptor(s: schema.Spec | None, description: str, ptype: int, live: bool) -> Any:
    """A ParameterDescriptor: the description, the allowed values, and the ROS range where ROS
    has one (a double or an integer with bounds; not for a live parameter, whose refusal
    must come from the node's own validator, one line naming the rule)."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
    desc = ParameterDescriptor(description=description, type=ptype)
    if s is None:
        return desc
    desc.additional_constraints = s.expected()
    if live or s.lo is None or s.hi is None or s.element:
        return desc
    if ptype == ParameterType.PARAMETER_DOUBLE and s.type == 'double':
        desc.floating_point_range = [FloatingPointRange(from_value=s.lo, to_value=s.hi, step=0.0)]
    elif ptype == ParameterType.PARAMETER_INTEGER and s.type == 'int':
        desc.integer_range = [IntegerRange(from_value=int(s.lo), to_value=int(s.hi), step=1)]
    return desc


def declare_parameters(node: Node, stack_node: str) -> None:
    """Declare the parameters of stack node `stack_node` from the schema (params/parameters.yaml):
    each that the schema says it declares (in its `nodes` and `declared_by`, with a default), with
    its default, description and range, live unless read_only (see declare). The others it reads
    (the robot, the trajectory, the gains) come from the params file when they are there."""
    for name, s in schema.SCHEMA.items():
        if s.declared_in(stack_node):
            declare(node, name, live=not s.read_only)


def declare(node: Node, name: str, default: Any = _SCHEMA_DEFAULT, description: str = '',
            live: bool = False) -> None:
    """Declare a node parameter with the schema's default, description and range, unless the
    params file already set it (then the descriptor is attached to the value it set)."""
    from rclpy.parameter import Parameter
    s = schema.SCHEMA.get(name)
    if default is _SCHEMA_DEFAULT:
        if s is None or not s.has_default:
            raise KeyError(f'{name}: no default in the schema')
        default = s.default
    description = description or (s.description if s is not None else '')
    if not node.has_parameter(name):
        ptype = Parameter.Type.from_parameter_value(default).value
        node.declare_parameter(name, default, _descriptor(s, description, ptype, live))
        return
    try:  # an out-of-range value is reported, in one line, by node_params
        node.set_descriptor(name, _descriptor(s, description, node.describe_parameter(name).type, live))
    except Exception:  # noqa: BLE001 - rclpy's InvalidParameterValueException and kin
        pass

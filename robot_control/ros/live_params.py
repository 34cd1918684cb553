"""Runtime parameter sets (`set_parameters` while a node runs), for the nodes that take them.

Which of a stack node's parameters are live and which read-only comes from the schema
(params/parameters.yaml, `read_only`), by exact name or, for a mapping section such as the
robot, by prefix. A live set is checked by the schema, then by the node's `apply` (its
start-up rules), and is in force from the next control step; a read-only one is refused with
"read-only at runtime: restart the node". Anything that is not this node's parameter is let
through unchanged.

Why no lock: the callback runs in the node's only thread (the single-threaded executor serves
the parameter services between subscription callbacks, see spin.Spinner), so `apply` may swap
attributes without one: no control step can run half with the old and half with the new
values. See docs/parameters.md and docs/architecture.md (live parameters).
"""
from __future__ import annotations

import array
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter

from robot_control.core.validation import ConfigError, ModelError
from robot_control.params.schema import SCHEMA, check_value

__all__ = ['READ_ONLY', 'matches', 'plain', 'one_line', 'live_for', 'read_only_for', 'LiveParameters']

READ_ONLY = 'read-only at runtime: restart the node'


def matches(name: str, patterns: Iterable[str]) -> bool:
    """True when `name` is one of `patterns` or lies under one ending in '.'."""
    return any(name == p or (p.endswith('.') and name.startswith(p)) for p in patterns)


def _pattern(name: str, s: Any) -> str:
    return name + '.' if s.type == 'mapping' else name


def live_for(node_name: str) -> tuple[str, ...]:
    """The parameters of stack node `node_name` that the schema says are live (read_only: false)."""
    return tuple(_pattern(n, s) for n, s in SCHEMA.items() if node_name in s.nodes and not s.read_only)


def read_only_for(node_name: str, live: Sequence[str] = ()) -> tuple[str, ...]:
    """Every parameter the schema says stack node `node_name` reads (a section as its prefix),
    but the `live` ones: for a node that takes no runtime set, a set would otherwise be accepted
    and ignored."""
    return tuple(_pattern(n, s) for n, s in SCHEMA.items() if node_name in s.nodes and not matches(n, live))


def plain(value: Any) -> Any:
    """A parameter value as node_params gives it at start-up (lists, not array.array)."""
    if isinstance(value, (array.array, tuple)):
        return list(value)
    return value


def one_line(text: str) -> str:
    return ' '.join(str(text).split())


class LiveParameters:
    """An on-set-parameters callback of stack node `node_name`: refuse read-only names, check live
    ones by the schema, then validate and apply them.

    `apply(changes)` gets the live changes as {dotted name: value} (all of one set call, each
    valid by the schema), validates them with the start-up rules and swaps in the result, or
    raises ConfigError, ModelError or ValueError (then nothing changed). It returns a short note
    for the log line ('' for none).
    """

    def __init__(self, node: Node, node_name: str, apply: Callable[[Mapping[str, Any]], str],
                 live: Sequence[str] | None = None) -> None:
        self.node, self.apply = node, apply
        self.live = live_for(node_name) if live is None else tuple(live)
        self.read_only = read_only_for(node_name, self.live)
        node.add_on_set_parameters_callback(self.on_set)

    @classmethod
    def none_live(cls, node: Node, node_name: str) -> LiveParameters:
        """For stack node `node_name` that reads its parameters at start-up only: a runtime set
        of any of them is refused ("read-only at runtime: restart the node"), not accepted and ignored."""
        return cls(node, node_name, lambda changes: '', live=())

    def on_set(self, parameters: list[Parameter]) -> SetParametersResult:
        changes: dict[str, Any] = {}
        # Names that are neither read-only nor live (e.g. another node's settings from a shared
        # params file) are none of this node's business: let through unchanged. rclpy runs this
        # same callback for the declarations at start-up: those are let through too.
        for p in parameters:
            if not self.node.has_parameter(p.name):
                continue  # being declared (start-up), not set
            if matches(p.name, self.read_only):
                return self.refuse(f'{p.name}: {READ_ONLY}')
            if matches(p.name, self.live):
                if p.type_ == Parameter.Type.NOT_SET:
                    return self.refuse(f'{p.name}: cannot be unset at runtime')
                changes[p.name] = plain(p.value)
        # rclpy stores the new ones after us
        was = {n: plain(self.node.get_parameter(n).value) for n in changes}
        # a set to the value in force changes nothing
        changes = {n: v for n, v in changes.items() if v != was[n]}
        if not changes:
            return SetParametersResult(successful=True)
        try:
            for name, value in changes.items():
                check_value(name, value)   # the schema's rule first: one line naming it
            note = self.apply(changes)
        except (ConfigError, ModelError, ValueError) as exc:
            why = one_line(str(exc))
            names = [n for n in changes if n in why]
            return self.refuse(why if names else f'{", ".join(changes)}: {why}')
        what = '; '.join(f'{n} {was[n]!r} -> {v!r}' for n, v in changes.items())
        self.node.get_logger().info(f'parameter change accepted: {what}' + (f' ({note})' if note else ''))
        return SetParametersResult(successful=True)

    def refuse(self, reason: str) -> SetParametersResult:
        reason = one_line(reason)
        self.node.get_logger().warning(f'parameter change refused: {reason}')
        return SetParametersResult(successful=False, reason=reason)

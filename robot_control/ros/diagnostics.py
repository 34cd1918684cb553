"""Every node's health on /diagnostics at 1 Hz, as diagnostic_updater publishes it.

One `diagnostic_msgs/DiagnosticStatus` per node (name: the node's full name), with its
figures as key/values and a level from stated thresholds: OK, WARN or ERROR, the message
naming what crossed which threshold. The topic is `diagnostics`, relative, so it is
`/diagnostics` (where diagnostic_updater and diagnostic_aggregator look) in the root
namespace and moves with `__ns` like the stack's other topics (two arms, two bags).
The period is wall time (steady clock): it reports the machine, not the simulation. The
timer is served by the Spinner's housekeeping (every 0.1 s), never on the control path.
`ROBOT_CONTROL_DIAGNOSTICS=off` in a node's environment makes no timer (a benchmark's
baseline, bench/bench_diagnostics.py); the publisher stays, silent.
"""
from __future__ import annotations

import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile

DIAGNOSTICS_NAME = 'diagnostics'
#: reliable, volatile, keep-last 10: what `ros2 topic echo` asks for by default.
DIAGNOSTICS_QOS = QoSProfile(depth=10)
PERIOD_S = 1.0

#: diagnostic_msgs levels are one byte: b'\x00' OK, b'\x01' WARN, b'\x02' ERROR (ordered as bytes)
OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR
LEVEL_NAMES = {OK: 'OK', WARN: 'WARN', ERROR: 'ERROR'}


@dataclass(frozen=True)
class Threshold:
    """`key` is WARN past `warn` and ERROR past `error`; past means above, or below if `below`."""

    key: str
    warn: float
    error: float
    below: bool = False

    def level(self, value: float) -> bytes:
        past = (lambda limit: value < limit) if self.below else (lambda limit: value > limit)
        return ERROR if past(self.error) else WARN if past(self.warn) else OK


def evaluate(values: Mapping[str, Any], thresholds: list[Threshold]) -> tuple[bytes, str]:
    """The worst level over the thresholds whose key has a number, and what crossed."""
    level, crossed = OK, []
    for t in thresholds:
        v = values.get(t.key)
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            continue
        lv = t.level(float(v))
        if lv != OK:
            limit = t.error if lv == ERROR else t.warn
            crossed.append(f'{t.key} {v:g} {"<" if t.below else ">"} {limit:g}')
            level = max(level, lv)
    return level, '; '.join(crossed) or 'ok'


class Diagnostics:
    """Publishes `report()` (figures) judged by `thresholds` every PERIOD_S seconds of wall time."""

    def __init__(self, node: Node, report: Callable[[], dict[str, Any]], thresholds: list[Threshold],
                 hardware_id: str = 'robot_control') -> None:
        self.node, self.report, self.thresholds, self.hardware_id = node, report, thresholds, hardware_id
        self.pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS_NAME, DIAGNOSTICS_QOS)
        self.published = 0
        self.timer = None
        if os.environ.get('ROBOT_CONTROL_DIAGNOSTICS', 'on') != 'off':
            self.timer = node.create_timer(PERIOD_S, self.publish,
                                           clock=Clock(clock_type=ClockType.STEADY_TIME))

    def status(self) -> DiagnosticStatus:
        values = self.report()
        level, message = evaluate(values, self.thresholds)
        return DiagnosticStatus(level=level, name=self.node.get_fully_qualified_name(),
                                message=message, hardware_id=self.hardware_id,
                                values=[KeyValue(key=k, value=_text(v)) for k, v in values.items()])

    def publish(self) -> None:
        msg = DiagnosticArray(status=[self.status()])
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self.pub.publish(msg)
        self.published += 1


class Window:
    """Increments of cumulative counters since the previous report (one diagnostics period)."""

    def __init__(self) -> None:
        self.last: dict[str, float] = {}
        self.t = time.monotonic()
        self.seconds = 0.0

    def tick(self) -> None:
        """Start a report: `seconds` is the wall time since the previous one."""
        now = time.monotonic()
        self.seconds, self.t = now - self.t, now

    def delta(self, key: str, total: float) -> float:
        d = total - self.last.get(key, 0)
        self.last[key] = total
        return d

    def rate(self, key: str, total: float) -> float:
        """Per wall second over the window."""
        return self.delta(key, total) / self.seconds if self.seconds > 0 else 0.0


def _text(v: Any) -> str:
    if isinstance(v, float):
        return f'{v:.6g}'
    return str(v)

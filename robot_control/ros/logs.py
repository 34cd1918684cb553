"""Log lines of the thin nodes: throttled on the clock they mean, and capped in length.

Which clock: warnings about messages (a bad state, a stale setpoint, a stray command) are
throttled in sim time, the node's ROS clock: under `use_sim_time` (the runner's lockstep) a
run logs the same lines however fast the machine steps it, and without it the ROS clock is
wall time. Statistics (compute and latency times) and the plant's lockstep reply timeout
stay on wall time (time.perf_counter / time.monotonic), since they measure the machine.
rclpy's own `throttle_duration_sec` is not used for this: it drops lines while a ROS clock
still reads 0 (before the first /clock), and it says nothing of the lines it dropped.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any

from robot_control.core.validation import MAX_LINE, capped  # noqa: F401  (one cap for logs and errors)


class Throttle:
    """One warning per `period` seconds of `now_ns()` for each key, the rest counted (the nodes'
    period is their `warning_period` parameter).

    The next line of a key says how many were held back since its last one. A clock that
    reads 0 (no /clock yet) or jumps back lets the line through.
    """

    def __init__(self, logger: Any, now_ns: Callable[[], int], period: float) -> None:
        self.logger, self.now_ns, self.period_ns = logger, now_ns, int(period * 1e9)
        self.last: dict[str, int] = {}
        self.held: dict[str, int] = {}

    def warning(self, key: str, text: str) -> bool:
        """Log text unless a line of this key was logged less than a period ago; True if logged."""
        now = self.now_ns()
        last = self.last.get(key)
        if last is not None and now > 0 and last <= now < last + self.period_ns:
            self.held[key] = self.held.get(key, 0) + 1
            return False
        held = self.held.pop(key, 0)
        if now > 0:
            self.last[key] = now
        self.logger.warning(capped(text + (f' (+{held} more like it)' if held else '')))
        return True

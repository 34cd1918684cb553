"""robot_control.ros.diagnostics: levels from stated thresholds (no DDS)."""
from __future__ import annotations

from robot_control.ros.diagnostics import ERROR, OK, WARN, Threshold, Window, evaluate


def test_levels_from_thresholds_above_and_below() -> None:
    th = [Threshold('safe_steps', 0, 20), Threshold('on_time_fraction', 0.999, 0.95, below=True)]
    assert evaluate({'safe_steps': 0, 'on_time_fraction': 1.0}, th) == (OK, 'ok')
    level, msg = evaluate({'safe_steps': 3, 'on_time_fraction': 0.998}, th)
    assert level == WARN and msg == 'safe_steps 3 > 0; on_time_fraction 0.998 < 0.999'
    level, msg = evaluate({'safe_steps': 1, 'on_time_fraction': 0.5}, th)
    assert level == ERROR and 'on_time_fraction 0.5 < 0.95' in msg


def test_figures_without_a_number_are_not_judged() -> None:
    th = [Threshold('compute_p99_us', 2500, 5000)]
    assert evaluate({'law': 'pd'}, th) == (OK, 'ok')
    assert evaluate({'compute_p99_us': True}, th) == (OK, 'ok')   # a bool is not a figure


def test_window_gives_increments_of_cumulative_counters() -> None:
    w = Window()
    assert w.delta('x', 5) == 5 and w.delta('x', 7) == 2 and w.delta('x', 7) == 0

"""The runner's verdicts: rates and floors, so that noise does not cry wolf (launch/runner.py health)."""
from __future__ import annotations

from typing import Any

from robot_control.launch.runner import health


def summary(mode: str = 'realtime', tip: float = 3.2e-4, offline_tip: float = 3.2e-4, **plant: Any) -> dict:
    stats = {'states': 24001, 'on_time_fraction': 0.9996, **plant}
    return {'node_stats': {'sim_plant': stats, 'computed_torque_controller': {'saturations': 0}},
            'timing': {}, 'mode': mode, 'offline_saturations': 0,
            'tracking': {'max_tip_error': tip}, 'offline_tracking': {'max_tip_error': offline_tip}}


def test_one_missed_tick_in_24000_is_reported_but_not_degraded() -> None:
    h = health(summary(missed_ticks=1, states=24000))
    assert h['verdict'] == 'ok' and h['missed_ticks'] == 1 and 0 < h['missed_fraction'] < 1e-4


def test_missed_ticks_past_the_budget_degrade() -> None:
    h = health(summary(missed_ticks=30, states=2000))
    assert h['degraded'] and '30 missed ticks (1.48 % of 2030 periods, > 0.1 %)' in h['verdict']


def test_a_tiny_error_is_not_degraded_by_its_ratio() -> None:
    h = health(summary(tip=4.9e-7, offline_tip=4.0e-8))   # 12x offline, but half a micrometre
    assert h['verdict'] == 'ok' and h['tracking_ratio_to_offline'] > 12


def test_a_real_tracking_loss_still_degrades() -> None:
    h = health(summary(tip=1.0e-3, offline_tip=3.2e-4))
    assert h['degraded'] and 'max tip error 3.12x offline' in h['verdict']


def test_a_safe_step_or_an_extra_saturation_still_degrades() -> None:
    assert 'safe steps' in health(summary(safe_steps=1))['verdict']
    s = summary()
    s['node_stats']['computed_torque_controller']['saturations'] = 2
    assert '2 saturated commands (offline 0)' in health(s)['verdict']

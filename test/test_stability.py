"""core/stability.py and its check: the sampled loop's limit r Kv dt < 2, refused in one line."""
from __future__ import annotations

import numpy as np
import pytest
from support.stack import CONFIG

import robot_control as rc
from robot_control.core.stability import SAMPLED_LIMIT, margins, spectral_radius
from robot_control.params.config import check_sampled_stability, with_changes


def _held_period(kp: float, kv: float, dt: float) -> np.ndarray:
    """One period of e'' = -(kv e' + kp e), the command held: the exact zero-order hold."""
    return np.array([[1 - kp * dt * dt / 2, dt - kv * dt * dt / 2], [-kp * dt, 1 - kv * dt]])


def test_the_radius_is_the_held_periods_eigenvalues() -> None:
    rng = np.random.default_rng(7)
    for _ in range(500):
        kp, kv, dt, r = rng.uniform(1, 1e5), rng.uniform(1, 3e3), rng.uniform(1e-4, 2e-2), rng.uniform(0.5, 2)
        want = max(abs(np.linalg.eigvals(_held_period(kp * r, kv * r, dt))))
        assert spectral_radius(np.array([kp]), np.array([kv]), dt, r)[0] == pytest.approx(want, rel=1e-9)


@pytest.mark.parametrize('zeta', [0.7, 1.0, 2.0])
def test_the_limit_is_kv_dt_two(zeta: float) -> None:
    dt = 0.005
    for kv_dt, stable in ((0.98 * SAMPLED_LIMIT, True), (1.02 * SAMPLED_LIMIT, False)):
        kv = kv_dt / dt
        kp = (kv / (2 * zeta)) ** 2
        assert margins(np.array([kp]), np.array([kv]), dt)[0].stable is stable


def test_a_simulation_diverges_exactly_when_the_check_says_so() -> None:
    """The lecture's computed torque, offline at 200 Hz: 10 % mass error tracks, 25 % diverges."""
    params = rc.load_params(CONFIG)
    plant = rc.build_model(params)
    for mass, diverges in ((0.10, False), (0.25, True)):
        p = with_changes(params, {'controller.model_error.mass': mass, 'controller.model_error.com': 0.0})
        law = rc.build_law(p, rc.estimate_model(p, plant))
        result = rc.simulate(plant, law, rc.build_trajectory(p, plant, 'fast'))
        assert (result.saturations > 0) is diverges, (mass, result.saturations)
        if diverges:
            with pytest.raises(rc.ConfigError, match='mass ratio 1.25 = 2.12, past the sampled limit 2'):
                check_sampled_stability(p, law, 200.0)
        else:
            assert check_sampled_stability(p, law, 200.0) == ''


@pytest.mark.parametrize('change', [
    {'controller.natural_frequency': [500.0, 500.0]}, {'controller.natural_frequency': [1.0e4, 1.0e4]},
    {'controller.damping_ratio': [100.0, 100.0]}, {'controller.model_error.mass': 0.99}])
def test_the_four_attack_sets_are_refused_in_one_line_unless_allowed(change: dict[str, object]) -> None:
    params = with_changes(rc.load_params(CONFIG), change)
    law = rc.build_law(params, rc.estimate_model(params, rc.build_model(params)))
    with pytest.raises(rc.ConfigError) as info:
        check_sampled_stability(params, law, 200.0)
    assert ('\n' not in str(info.value) and 'joint1' in str(info.value)
            and 'sampled limit 2' in str(info.value))
    allowed = with_changes(params, {'controller.allow_unstable_gains': True})
    assert 'accepted: controller.allow_unstable_gains is true' in check_sampled_stability(allowed, law, 200.0)


def test_laws_without_the_model_in_alpha_and_a_slower_rate() -> None:
    params = with_changes(rc.load_params(CONFIG), {'controller.natural_frequency': [500.0, 500.0]})
    plant = rc.build_model(params)
    assert check_sampled_stability(params, rc.build_law(params, plant, 'pd'), 200.0) == ''
    # the lecture's gains: Kv dt 3.4 at 100 Hz
    with pytest.raises(rc.ConfigError, match='unstable at 100 Hz'):
        check_sampled_stability(rc.load_params(CONFIG), rc.build_law(rc.load_params(CONFIG), plant), 100.0)


def test_light_damping_is_refused_by_its_own_rule() -> None:
    """w dt > 4 zeta: Kv dt is small, yet the held loop diverges (Kp dt >= 2 Kv)."""
    params = with_changes(rc.load_params(CONFIG), {'controller.natural_frequency': [1000.0, 1000.0],
                                                   'controller.damping_ratio': [0.15, 0.15]})
    law = rc.build_law(params, rc.build_model(params))   # Kv dt = 1.5
    with pytest.raises(rc.ConfigError, match=r'joint1 has Kp dt = 5e\+03 is not below 2 Kv = 600'):
        check_sampled_stability(params, law, 200.0)

"""The lecture's 2R study, fast case, in loose bands (config/lecture_2r.yaml; link 2 is assumed).

Sampled = 200 Hz zero-order hold (what the stack does); continuous = law inside DOP853
(what the lecture simulated). Continuous mode is slow, so only the feed-forward exact case
uses it.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from robot_control.core.simulate import period_ns, simulate, step_time
from robot_control.params.config import build_law, build_model, build_trajectory, load_params

LECTURE_YAML = Path(__file__).resolve().parents[1] / 'config' / 'lecture_2r.yaml'


@pytest.fixture(scope='module')
def setup():
    params = load_params(LECTURE_YAML)
    true = build_model(params)
    return params, true, build_trajectory(params, true, 'fast')


def run(setup, law: str, mode: str = 'sampled', uncertain: bool = False, **kw):
    params, true, traj = setup
    est = true.perturbed(0.10, 0.05) if uncertain else true
    rate = float(params['plant']['rate_hz'])
    return simulate(true, build_law(params, est, law), traj, rate_hz=rate, mode=mode,
                    substeps=int(params['plant']['substeps']), **kw)


def max_joint_error(r) -> float:
    return float(np.max(np.abs(r.q - r.q_d)))


def max_tip_error(r) -> float:
    return float(np.max(np.linalg.norm(r.tip - r.tip_d, axis=1)))


def test_time_grid(setup):
    r = run(setup, 'pd')
    assert len(r.t) == 401 and r.t[0] == 0.0 and r.t[-1] == 2.0
    assert r.t[137] == step_time(137, period_ns(200.0)) == 0.685
    np.testing.assert_allclose(r.tip_d[:, 0], 0.0, atol=1e-9)      # desired path on the Y axis
    assert r.info['mode'] == 'sampled' and r.saturations == 0


def test_pd_fast(setup):
    r = run(setup, 'pd')
    assert 0.02 <= max_joint_error(r) <= 0.035          # lecture ~0.03 rad
    assert 190.0 <= np.max(np.abs(r.tau[:, 0])) <= 250.0  # lecture ~225 N m
    assert 0.01 <= max_tip_error(r) <= 0.03             # lecture ~0.023 m


def test_feedforward_exact_sampled(setup):
    r = run(setup, 'feedforward')
    assert max_tip_error(r) < 1e-4                     # ZOH limits it to ~6e-6 m
    assert max_tip_error(r) > 1e-8                     # ... and it is not the continuous result
    pre = run(setup, 'feedforward', feedforward=True)  # effort precomputed along q_d, as published
    np.testing.assert_allclose(pre.q, r.q, rtol=0, atol=1e-12)


def test_feedforward_exact_continuous(setup):
    r = run(setup, 'feedforward', mode='continuous')
    assert r.info['mode'] == 'continuous'
    assert max_tip_error(r) < 1e-9                     # lecture ~1e-10 m


def test_computed_torque_uncertain_sampled(setup):
    r = run(setup, 'computed_torque', uncertain=True)
    assert 1e-5 <= max_tip_error(r) <= 1e-3             # lecture ~1e-4 m
    assert max_joint_error(r) < 0.1 * max_joint_error(run(setup, 'pd'))


def test_cartesian_computed_torque_uncertain_sampled(setup):
    r = run(setup, 'cartesian_computed_torque', uncertain=True)
    assert 1e-5 <= max_tip_error(r) <= 1e-3             # lecture ~1e-4 m


def test_start_off_the_trajectory_converges(setup):
    _, _, traj = setup
    q0 = traj.sample(0.0).q + np.array([0.05, -0.05])
    r = run(setup, 'computed_torque', q0=q0)
    assert np.max(np.abs(r.q[0] - r.q_d[0])) == pytest.approx(0.05)
    assert np.max(np.abs(r.q[-1] - r.q_d[-1])) < 1e-4


def test_bad_mode(setup):
    with pytest.raises(ValueError, match='^mode:'):
        run(setup, 'pd', mode='euler')

"""adaptive_computed_torque (core/adaptive.py): the polarised regressor against Christoffel symbols
by finite differences, the projection onto the consistent set, and the repeated fast case offline:
the tip error falls pass by pass from the +10 %/+5 % prior, where computed torque stays put."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from robot_control.core.adaptive import (
    AdaptiveComputedTorque,
    adaptive_regressor,
    project_consistent,
    pseudo_inertias,
    split_gains,
)
from robot_control.core.identification import is_physically_consistent
from robot_control.core.simulate import simulate
from robot_control.core.validation import ConfigError
from robot_control.params.config import build_gains, build_law, build_model, build_trajectory, load_params

REPO = Path(__file__).resolve().parent.parent
LECTURE = REPO / 'config' / 'lecture_2r.yaml'
PANDA = REPO / 'config' / 'panda.yaml'
PASS_STEPS = 400   # one fast pass: 2 s at 200 Hz


def christoffel_c(model, q: np.ndarray, qd: np.ndarray, h: float = 1e-5) -> np.ndarray:
    """C(q, qd) from the Christoffel symbols of M, with dM/dq by central differences."""
    n = model.dof
    dM = np.zeros((n, n, n))   # dM[:, :, k] = dM / dq_k
    for k in range(n):
        dq = np.zeros(n)
        dq[k] = h
        dM[:, :, k] = (model.mass_matrix(q + dq) - model.mass_matrix(q - dq)) / (2 * h)
    # Gamma_ijk = (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i) / 2;  C_ij = sum_k Gamma_ijk qd_k
    gamma = 0.5 * (dM + dM.transpose(0, 2, 1) - dM.transpose(2, 1, 0))
    return np.einsum('ijk,k->ij', gamma, qd)


@pytest.mark.parametrize('config', [LECTURE, PANDA])
def test_the_polarised_regressor_is_the_christoffel_coriolis_term(config: Path) -> None:
    model = build_model(load_params(config))
    theta = model.dynamic_parameters()
    rng = np.random.default_rng(4)
    for _ in range(5):
        q, qd, qr, qrr = rng.uniform(-1.0, 1.0, (4, model.dof))
        Y = adaptive_regressor(model, q, qd, qr, qrr)
        want = (model.mass_matrix(q) @ qrr + christoffel_c(model, q, qd) @ qr + model.gravity(q)
                + model.friction(qd))
        assert np.max(np.abs(Y @ theta - want)) <= 1e-9 * max(1.0, np.max(np.abs(want)))
        # with qr = qd it is the inverse dynamics
        same = adaptive_regressor(model, q, qd, qd, qrr) @ theta
        assert np.allclose(same, model.inverse_dynamics(q, qd, qrr), rtol=0, atol=1e-9)


def test_the_gains_split_into_lambda_and_k_with_computed_torques_error_dynamics() -> None:
    params = load_params(LECTURE)
    g = build_gains(params, 2)
    lam, k = split_gains(g)
    assert np.allclose(lam + k, g.kv) and np.allclose(lam * k, g.kp) and np.all(lam > 0)


def test_the_projection_keeps_every_pseudo_inertia_positive_definite_under_a_hostile_gradient() -> None:
    model = build_model(load_params(PANDA))
    theta0 = theta = model.dynamic_parameters()
    floors = 1e-6 * np.trace(pseudo_inertias(theta, model.dof), axis1=1, axis2=2)
    rng = np.random.default_rng(5)
    for _ in range(50):   # each step pushes every parameter down by up to ~10x its prior size
        step = 10.0 * np.abs(rng.normal(size=theta.shape)) * (np.abs(theta0) + 1e-3)
        theta = project_consistent(theta - step, model.dof, floors)
        assert is_physically_consistent(theta, model.dof)
        w = np.linalg.eigvalsh(pseudo_inertias(theta, model.dof))
        assert np.all(w[:, 0] >= floors - 1e-12 * np.max(np.abs(w), axis=1))   # the floor, to rounding


def passes(out) -> list[float]:
    err = np.linalg.norm(out.tip - out.tip_d, axis=1)
    return [float(err[k * PASS_STEPS:(k + 1) * PASS_STEPS + 1].max()) for k in range(len(err) // PASS_STEPS)]


def test_the_repeated_fast_case_learns_pass_by_pass_where_computed_torque_stays() -> None:
    params = load_params(LECTURE)
    true = build_model(params)
    prior = true.perturbed(0.10, 0.05)
    traj = build_trajectory(params, true, 'fast_x10')
    law = build_law(params, prior, 'adaptive_computed_torque')
    assert isinstance(law, AdaptiveComputedTorque) and law.gamma == 10.0
    estimates = []
    torque = law.torque

    def watched(*args):   # every step's estimate
        out = torque(*args)
        estimates.append(law.estimate())
        return out
    law.torque = watched
    adaptive = simulate(true, law, traj, rate_hz=200.0)
    fixed = simulate(true, build_law(params, prior, 'computed_torque'), traj, rate_hz=200.0)
    a, c = passes(adaptive), passes(fixed)
    print('adaptive passes', ' '.join(f'{x:.2e}' for x in a))
    print('computed torque passes', ' '.join(f'{x:.2e}' for x in c))
    assert len(a) == 10 and a[-1] <= 3e-5 and min(c) >= 3e-4
    assert adaptive.saturations == 0
    assert all(np.all(np.isfinite(th)) and is_physically_consistent(th, 2) for th in estimates)
    # frozen: the estimate stays where it is
    law.frozen = True
    before = law.estimate()
    simulate(true, law, build_trajectory(params, true, 'fast'), rate_hz=200.0)
    assert np.array_equal(law.estimate(), before)


def test_lambda_given_as_a_parameter_is_used_and_a_bad_one_is_refused() -> None:
    params = load_params(LECTURE)
    prior = build_model(params).perturbed(0.10, 0.05)
    derived = build_law(params, prior, 'adaptive_computed_torque')
    ctl = params['controller']
    same = build_law(dict(params, controller=dict(ctl, adaptation={'lambda': derived.lam.tolist()})), prior,
                     'adaptive_computed_torque')
    assert np.array_equal(same.lam, derived.lam) and np.allclose(same.k, derived.k, rtol=1e-12)
    other = build_law(dict(params, controller=dict(ctl, adaptation={'lambda': [20.0, 30.0]})), prior,
                      'adaptive_computed_torque')
    assert other.lam.tolist() == [20.0, 30.0] and np.allclose(other.k, other.gains.kv - other.lam)
    for bad in ([20.0], [-1.0, 30.0], [1e5, 30.0]):   # wrong length, not positive, beyond Kv
        with pytest.raises(ConfigError, match='controller.adaptation.lambda'):
            build_law(dict(params, controller=dict(ctl, adaptation={'lambda': bad})), prior,
                      'adaptive_computed_torque')

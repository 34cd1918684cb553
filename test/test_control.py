"""Control-law partitioning: each special case against its formula."""
from __future__ import annotations

import copy
import re
from pathlib import Path

import numpy as np
import pytest

from robot_control.core.laws import (
    PD,
    CartesianComputedTorque,
    ComputedTorque,
    FeedForward,
    Gains,
    PDGravity,
    ReferenceShapedServo,
    make_law,
    shape_reference,
)
from robot_control.core.model import RobotModel
from robot_control.core.trajectory import Setpoint
from robot_control.core.validation import ConfigError
from robot_control.params.config import load_model, load_params

LECTURE_YAML = Path(__file__).resolve().parents[1] / 'config' / 'lecture_2r.yaml'
PANDA = {'urdf': 'example-robot-data:panda_description/urdf/panda.urdf',
         'joints': [f'panda_joint{i}' for i in range(1, 8)], 'tip_frame': 'panda_hand'}
GAINS = Gains.from_natural_frequency([85.0, 75.0], [2.0, 2.0])
NO_LIMITS = np.full(2, np.inf)


@pytest.fixture(scope='module')
def model() -> RobotModel:
    return load_model(LECTURE_YAML)


@pytest.fixture(scope='module')
def friction_model() -> RobotModel:
    robot = copy.deepcopy(load_params(LECTURE_YAML)['robot'])
    robot['joint1'].update(friction_viscous=3.0, friction_coulomb=4.0)
    robot['joint2'].update(friction_viscous=1.5, friction_coulomb=2.0)
    return load_model(robot)


def cases(n: int, seed: int, dof: int = 2):
    """(q, qd, desired) with the state near the desired one, as in tracking."""
    rng = np.random.default_rng(seed)
    for k in range(n):
        q_d, qd_d, qdd_d = rng.uniform(-np.pi, np.pi, dof), rng.uniform(-2, 2, dof), rng.uniform(-8, 8, dof)
        q, qd = q_d + rng.normal(0, 0.05, dof), qd_d + rng.normal(0, 0.3, dof)
        yield q, qd, Setpoint(0.01 * k, q_d, qd_d, qdd_d)


def servo(g: Gains, sp: Setpoint, q, qd) -> np.ndarray:
    return sp.qdd + g.kv * (sp.qd - qd) + g.kp * (sp.q - q)


def test_gains_from_natural_frequency():
    np.testing.assert_allclose(GAINS.kp, [85.0**2, 75.0**2], rtol=1e-15)
    np.testing.assert_allclose(GAINS.kv, [2 * 2.0 * 85.0, 2 * 2.0 * 75.0], rtol=1e-15)
    g = Gains.from_natural_frequency([10.0], [1.0])
    assert g.kp.tolist() == [100.0] and g.kv.tolist() == [20.0]
    assert g.kv[0] == 2 * np.sqrt(g.kp[0])     # critical damping at xi = 1


@pytest.mark.parametrize('kp,kv,name', [([-1.0, 1.0], [1.0, 1.0], 'controller.kp'),
                                        ([1.0, 1.0], [1.0, -2.0], 'controller.kv'),
                                        ([0.0, 1.0], [1.0, 1.0], 'controller.kp'),
                                        ([np.nan, 1.0], [1.0, 1.0], 'controller.kp')])
def test_bad_gains_raise_config_error(kp, kv, name):
    with pytest.raises(ConfigError, match=re.escape(name)):
        Gains(np.array(kp), np.array(kv))


def test_bad_natural_frequency_raises_config_error():
    for w, z in (([-85.0, 75.0], [2.0, 2.0]), ([85.0, 75.0], [2.0, -2.0]), ([85.0, 75.0], [2.0])):
        with pytest.raises(ConfigError, match=re.escape('controller.natural_frequency')):
            Gains.from_natural_frequency(w, z)


def test_pd_is_the_formula(model):
    law = PD(model, GAINS, NO_LIMITS)
    for q, qd, sp in cases(20, seed=1):
        np.testing.assert_allclose(law.update(sp.t, q, qd, sp), servo(GAINS, sp, q, qd), rtol=1e-15,
                                   atol=1e-12)


def test_pd_gravity_adds_g(model):
    pd, pdg = PD(model, GAINS, NO_LIMITS), PDGravity(model, GAINS, NO_LIMITS)
    for q, qd, sp in cases(20, seed=2):
        diff = pdg.update(sp.t, q, qd, sp) - pd.update(sp.t, q, qd, sp)
        np.testing.assert_allclose(diff, model.gravity(q), rtol=0, atol=1e-9)


@pytest.mark.parametrize('which', ['frictionless', 'friction'])
def test_computed_torque_with_exact_model_gives_linear_error_dynamics(which, model, friction_model):
    m = model if which == 'frictionless' else friction_model
    law = ComputedTorque(m, GAINS, NO_LIMITS)
    for q, qd, sp in cases(50, seed=3):
        qdd = m.forward_dynamics(q, qd, law.update(sp.t, q, qd, sp))
        # e'' + Kv e' + Kp e = 0  <=>  qdd = qdd_d + Kv e' + Kp e
        np.testing.assert_allclose(qdd, servo(GAINS, sp, q, qd), rtol=0, atol=1e-9)


def test_computed_torque_with_estimate_does_not_cancel(model):
    law = ComputedTorque(model.perturbed(0.10, 0.05), GAINS, NO_LIMITS)
    q, qd, sp = next(cases(1, seed=4))
    assert np.max(np.abs(model.forward_dynamics(q, qd, law.update(0.0, q, qd, sp))
                         - servo(GAINS, sp, q, qd))) > 0.1


def test_feedforward_formula_and_precomputed_effort(friction_model):
    m = friction_model
    law = FeedForward(m, GAINS, NO_LIMITS)
    for q, qd, sp in cases(20, seed=5):
        tau = law.update(sp.t, q, qd, sp)
        pd = GAINS.kv * (sp.qd - qd) + GAINS.kp * (sp.q - q)
        expected = m.inverse_dynamics(sp.q, sp.qd, sp.qdd) + m.mass_matrix(sp.q) @ pd
        np.testing.assert_allclose(tau, expected, rtol=0, atol=1e-9)
        with_effort = Setpoint(sp.t, sp.q, sp.qd, sp.qdd, law.model_torque(sp))
        np.testing.assert_allclose(law.update(sp.t, q, qd, with_effort), tau, rtol=0, atol=1e-12)
        # the effort really is used: a different one shifts the torque by the difference
        shifted = Setpoint(sp.t, sp.q, sp.qd, sp.qdd, law.model_torque(sp) + [1.0, -2.0])
        np.testing.assert_allclose(law.update(sp.t, q, qd, shifted) - tau, [1.0, -2.0], atol=1e-9)


def test_feedforward_on_the_desired_state_is_exact_inverse_dynamics(model):
    law = FeedForward(model, GAINS, NO_LIMITS)
    _, _, sp = next(cases(1, seed=6))
    tau = law.update(0.0, sp.q, sp.qd, sp)
    np.testing.assert_allclose(model.forward_dynamics(sp.q, sp.qd, tau), sp.qdd, atol=1e-9)


def test_shape_reference_formula():
    sp = Setpoint(0.0, np.array([0.1, -0.2]), np.array([1.0, 2.0]), np.array([-3.0, 4.0]))
    kp, kv = GAINS.kp, GAINS.kv
    np.testing.assert_allclose(shape_reference(sp, kp, kv), sp.q + sp.qdd / kp + kv / kp * sp.qd, rtol=1e-15)
    v = np.array([50.0, -20.0])
    np.testing.assert_allclose(shape_reference(sp, kp, kv, v) - shape_reference(sp, kp, kv), v / kp,
                               rtol=1e-12)


def test_reference_shaping_without_model_is_pd(model):
    shaped, pd = ReferenceShapedServo(model, GAINS, effort_limits=NO_LIMITS), PD(model, GAINS, NO_LIMITS)
    for q, qd, sp in cases(20, seed=7):
        np.testing.assert_allclose(shaped.update(sp.t, q, qd, sp), pd.update(sp.t, q, qd, sp), rtol=1e-12,
                                   atol=1e-10)


def test_reference_shaping_with_model_is_model_torque_plus_pd(friction_model):
    m = friction_model
    shaped = ReferenceShapedServo(m, GAINS, model_based=True, effort_limits=NO_LIMITS)
    for q, qd, sp in cases(20, seed=8):
        expected = m.inverse_dynamics(sp.q, sp.qd, sp.qdd) + servo(GAINS, sp, q, qd)
        np.testing.assert_allclose(shaped.update(sp.t, q, qd, sp), expected, rtol=0, atol=1e-9)
    assert make_law('reference_shaping_model', m, GAINS).model_based
    assert not make_law('reference_shaping', m, GAINS).model_based


def _commanded_tip_acceleration(m: RobotModel, law: CartesianComputedTorque, q, qd, sp) -> np.ndarray:
    ax, g = law.axes, law.task_gains
    J_d = m.jacobian(sp.q)[ax]
    x_d, xd_d = m.tip_position(sp.q)[ax], J_d @ sp.qd
    xdd_d = J_d @ sp.qdd + m.jacobian_dot_qd(sp.q, sp.qd)[ax]
    x, xd = m.tip_position(q)[ax], m.jacobian(q)[ax] @ qd
    return xdd_d + g.kv * (xd_d - xd) + g.kp * (x_d - x)


def test_cartesian_computed_torque_gives_the_commanded_tip_acceleration(model):
    law = make_law('cartesian_computed_torque', model, GAINS, task_axes=(0, 1), effort_limits=NO_LIMITS)
    assert isinstance(law, CartesianComputedTorque)
    np.testing.assert_allclose(law.task_gains.kp, GAINS.kp)   # default: joint gains on x, y
    n = 0
    for q, qd, sp in cases(40, seed=10):
        if abs(np.sin(q[1])) < 0.2 or abs(np.sin(sp.q[1])) < 0.2:
            continue   # stay away from the straight-arm singularity
        n += 1
        qdd = model.forward_dynamics(q, qd, law.update(sp.t, q, qd, sp))
        tip_acc = model.jacobian(q)[:2] @ qdd + model.jacobian_dot_qd(q, qd)[:2]
        np.testing.assert_allclose(tip_acc, _commanded_tip_acceleration(model, law, q, qd, sp), rtol=0,
                                   atol=1e-7)
    assert n > 20


def test_cartesian_computed_torque_on_a_redundant_arm():
    panda = load_model(PANDA)
    g7 = Gains.from_natural_frequency([20.0] * 7, [1.0] * 7)
    law = CartesianComputedTorque(panda, g7, Gains.from_natural_frequency([30.0] * 3, [1.0] * 3), [0, 1, 2],
                                  effort_limits=np.full(7, np.inf))
    base = np.array([0.0, -0.5, 0.0, -2.0, 0.0, 1.5, 0.8])
    for q, qd, sp in cases(10, seed=11, dof=7):
        q, sp = base + 0.1 * q, Setpoint(sp.t, base + 0.1 * sp.q, sp.qd, sp.qdd)
        qdd = panda.forward_dynamics(q, qd, law.update(sp.t, q, qd, sp))
        tip_acc = panda.jacobian(q)[:3] @ qdd + panda.jacobian_dot_qd(q, qd)[:3]
        np.testing.assert_allclose(tip_acc, _commanded_tip_acceleration(panda, law, q, qd, sp), rtol=0,
                                   atol=1e-7)


def test_effort_saturation_clips_and_counts(model):
    law = PD(model, GAINS, effort_limits=np.array([100.0, 50.0]))
    sp = Setpoint(0.0, np.array([1.0, -1.0]), np.zeros(2), np.zeros(2))
    tau = law.update(0.0, np.zeros(2), np.zeros(2), sp)            # Kp e = [7225, -5625]
    np.testing.assert_array_equal(tau, [100.0, -50.0])
    assert law.saturations == 1 and law.last_saturated
    small = Setpoint(0.0, np.array([0.001, 0.001]), np.zeros(2), np.zeros(2))
    np.testing.assert_allclose(law.update(0.0, np.zeros(2), np.zeros(2), small), GAINS.kp * 0.001)
    assert law.saturations == 1 and not law.last_saturated
    law.update(0.0, np.zeros(2), np.zeros(2), sp)
    assert law.saturations == 2 and law.last_saturated
    # the model's own limits (1000 N m in the lecture file) are the default
    law = PD(model, GAINS)
    np.testing.assert_array_equal(law.update(0.0, np.zeros(2), np.zeros(2), sp), [1000.0, -1000.0])


def test_law_input_checks(model):
    law = ComputedTorque(model, GAINS)
    sp = Setpoint(0.0, np.zeros(2), np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError, match=r'^q:'):
        law.update(0.0, [np.nan, 0.0], np.zeros(2), sp)
    with pytest.raises(ValueError, match=r'^qd:'):
        law.update(0.0, np.zeros(2), np.zeros(3), sp)
    with pytest.raises(ValueError, match=r'^desired\.qdd:'):
        law.update(0.0, np.zeros(2), np.zeros(2),
                   Setpoint(0.0, np.zeros(2), np.zeros(2), np.array([np.inf, 0.0])))
    with pytest.raises(ConfigError, match=re.escape('controller.law')):
        make_law('sliding_mode', model, GAINS)
    with pytest.raises(ConfigError, match=re.escape('controller.kp')):
        PD(model, Gains.from_natural_frequency([1.0, 2.0, 3.0], [1.0, 1.0, 1.0]))

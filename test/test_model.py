"""RobotModel against a hand-written 2R oracle, plus URDF robots and input checks."""
from __future__ import annotations

import copy
import re
from pathlib import Path

import numpy as np
import pytest
from support import oracle_2r as oracle

from robot_control.core.model import RobotModel, resolve_urdf
from robot_control.core.validation import ModelError
from robot_control.params.config import load_model, load_params

ROOT = Path(__file__).resolve().parents[1]
LECTURE_YAML = ROOT / 'config' / 'lecture_2r.yaml'
PANDA_JOINTS = [f'panda_joint{i}' for i in range(1, 8)]
PANDA = {'urdf': 'example-robot-data:panda_description/urdf/panda.urdf', 'joints': PANDA_JOINTS,
         'tip_frame': 'panda_hand'}
UR5_URDF = 'example-robot-data:ur_description/urdf/ur5_robot.urdf'
ATOL = 1e-10


def robot_dict() -> dict:
    """The `robot` section of config/lecture_2r.yaml as a fresh, mutable dict."""
    return copy.deepcopy(load_params(LECTURE_YAML)['robot'])


@pytest.fixture(scope='module')
def model() -> RobotModel:
    return load_model(LECTURE_YAML)


@pytest.fixture(scope='module')
def panda() -> RobotModel:
    return load_model(PANDA)


def random_states(n: int, seed: int, dof: int = 2):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yield (rng.uniform(-np.pi, np.pi, dof), rng.uniform(-3.0, 3.0, dof), rng.uniform(-10.0, 10.0, dof))


# -- the 2R oracle --------------------------------------------------------------------------
def test_matches_closed_form_oracle_at_200_random_states(model):
    p = oracle.LECTURE
    for q, qd, qdd in random_states(200, seed=20240601):
        M, C, G = oracle.mass_matrix(p, q), oracle.coriolis(p, q, qd), oracle.gravity(p, q)
        np.testing.assert_allclose(model.mass_matrix(q), M, rtol=0, atol=ATOL)
        np.testing.assert_allclose(model.coriolis(q, qd), C, rtol=0, atol=ATOL)
        np.testing.assert_allclose(model.gravity(q), G, rtol=0, atol=ATOL)
        np.testing.assert_allclose(model.inverse_dynamics(q, qd, qdd), M @ qdd + C + G, rtol=0, atol=ATOL)
        np.testing.assert_allclose(model.tip_position(q), oracle.tip(p, q), rtol=0, atol=ATOL)


def test_gravity_points_along_minus_y(model):
    # Arm horizontal along +X: gravity torque is maximal and positive (holds the arm up).
    G = model.gravity([0.0, 0.0])
    p = oracle.LECTURE
    assert G[0] == pytest.approx(p.g * (p.m1 * p.r1 + (p.m2 + p.mp) * p.l1 + p.m2 * p.r2 + p.mp * p.l2),
                                 abs=1e-9)
    # Arm straight up along +Y: no gravity torque.
    np.testing.assert_allclose(model.gravity([np.pi / 2, 0.0]), 0.0, atol=1e-10)


def test_inverse_forward_dynamics_round_trip(model):
    for q, qd, qdd in random_states(50, seed=7):
        tau = model.inverse_dynamics(q, qd, qdd)
        np.testing.assert_allclose(model.forward_dynamics(q, qd, tau), qdd, rtol=0, atol=1e-9)


def test_mass_matrix_symmetric_positive_definite(model):
    for q, _, _ in random_states(50, seed=3):
        M = model.mass_matrix(q)
        assert np.array_equal(M, M.T)
        assert np.min(np.linalg.eigvalsh(M)) > 0.1


# -- friction -------------------------------------------------------------------------------
FV, FC = np.array([3.0, 1.5]), np.array([4.0, 2.0])


@pytest.fixture(scope='module')
def friction_model() -> RobotModel:
    robot = robot_dict()
    for name, fv, fc in zip(robot['joints'], FV, FC, strict=False):
        robot[name]['friction_viscous'], robot[name]['friction_coulomb'] = float(fv), float(fc)
    return load_model(robot)


def test_friction_enters_inverse_dynamics_and_is_removed_by_forward_dynamics(model, friction_model):
    assert friction_model.has_friction and not model.has_friction
    for q, qd, qdd in random_states(30, seed=11):
        F = FV * qd + FC * np.tanh(qd / 1e-3)
        np.testing.assert_allclose(friction_model.friction(qd), F, rtol=0, atol=1e-12)
        tau = friction_model.inverse_dynamics(q, qd, qdd)
        np.testing.assert_allclose(tau - model.inverse_dynamics(q, qd, qdd), F, rtol=0, atol=1e-9)
        np.testing.assert_allclose(friction_model.forward_dynamics(q, qd, tau), qdd, rtol=0, atol=1e-9)
        # the frictionless model driven by the same torque accelerates differently
        assert np.max(np.abs(model.forward_dynamics(q, qd, tau) - qdd)) > 1e-3
    # friction does not leak into M, C or G
    q, qd = np.array([0.4, -1.1]), np.array([1.3, -0.7])
    np.testing.assert_allclose(friction_model.coriolis(q, qd), model.coriolis(q, qd), atol=1e-12)
    np.testing.assert_allclose(friction_model.gravity(q), model.gravity(q), atol=1e-12)


# -- kinematics -----------------------------------------------------------------------------
def _rotation_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector of a small rotation R (world axes)."""
    angle = np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2.0
    return w if angle < 1e-12 else w * angle / np.sin(angle)


def _fd_jacobian(m: RobotModel, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    J = np.zeros((6, m.dof))
    for i in range(m.dof):
        dq = np.zeros(m.dof)
        dq[i] = h
        (pa, Ra), (pb, Rb) = m.forward_kinematics(q + dq), m.forward_kinematics(q - dq)
        J[:3, i] = (pa - pb) / (2 * h)
        J[3:, i] = _rotation_log(Ra @ Rb.T) / (2 * h)
    return J


@pytest.mark.parametrize('which', ['2r', 'panda'])
def test_jacobian_matches_finite_differences_of_forward_kinematics(which, model, panda):
    m = model if which == '2r' else panda
    rng = np.random.default_rng(5)
    for _ in range(5):
        q = rng.uniform(-1.5, 1.5, m.dof)
        np.testing.assert_allclose(m.jacobian(q), _fd_jacobian(m, q), rtol=0, atol=1e-7)


def test_2r_jacobian_closed_form_and_orientation(model):
    q = np.array([0.7, -0.4])
    s1, c1, s12, c12 = np.sin(0.7), np.cos(0.7), np.sin(0.3), np.cos(0.3)
    J = model.jacobian(q)
    np.testing.assert_allclose(J[:2], [[-s1 - s12, -s12], [c1 + c12, c12]], atol=1e-12)
    np.testing.assert_allclose(J[2:5], 0.0, atol=1e-12)
    np.testing.assert_allclose(J[5], [1.0, 1.0], atol=1e-12)
    _, R = model.forward_kinematics(q)
    np.testing.assert_allclose(R, [[c12, -s12, 0], [s12, c12, 0], [0, 0, 1]], atol=1e-12)


@pytest.mark.parametrize('which', ['2r', 'panda'])
def test_jacobian_dot_qd_matches_finite_difference(which, model, panda):
    m = model if which == '2r' else panda
    rng = np.random.default_rng(9)
    h = 1e-6
    for _ in range(5):
        q, qd = rng.uniform(-1.5, 1.5, m.dof), rng.uniform(-2.0, 2.0, m.dof)
        fd = (m.jacobian(q + qd * h) @ qd - m.jacobian(q - qd * h) @ qd) / (2 * h)
        got = m.jacobian_dot_qd(q, qd)
        assert np.max(np.abs(got)) > 0.1
        np.testing.assert_allclose(got, fd, rtol=0, atol=1e-6)


# -- model uncertainty ----------------------------------------------------------------------
@pytest.mark.parametrize('sign', [1.0, -1.0])
def test_perturbed_scales_masses_and_cg_as_documented(model, sign):
    est = model.perturbed(0.10, 0.05, sign=sign)
    p_est = oracle.LECTURE.perturbed(0.10, 0.05, sign)
    for q, qd, _ in random_states(20, seed=13):
        np.testing.assert_allclose(est.gravity(q), oracle.gravity(p_est, q), rtol=0, atol=ATOL)
        np.testing.assert_allclose(est.mass_matrix(q), oracle.mass_matrix(p_est, q), rtol=0, atol=ATOL)
        np.testing.assert_allclose(est.coriolis(q, qd), oracle.coriolis(p_est, q, qd), rtol=0, atol=ATOL)
    # G grows by roughly (1 + 0.10)(1 + 0.05) on the links: a change the controller sees
    q = np.zeros(2)
    assert sign * (est.gravity(q)[0] - model.gravity(q)[0]) > 20.0
    # kinematics (link lengths, tip) stay exact
    np.testing.assert_allclose(est.tip_position([0.3, 0.9]), model.tip_position([0.3, 0.9]), atol=1e-14)
    # the true model is untouched
    np.testing.assert_allclose(model.gravity(q), oracle.gravity(oracle.LECTURE, q), atol=ATOL)


def _seed_with_all_plus_signs(n: int) -> int:
    for seed in range(1000):
        rng = np.random.default_rng(seed)
        if all(float(rng.choice([-1.0, 1.0])) == 1.0 for _ in range(n)):
            return seed
    raise AssertionError('no seed found')


def test_perturbed_with_seed_matches_signed_estimate_when_signs_agree(model):
    seed = _seed_with_all_plus_signs(model.dof)
    a, b = model.perturbed(0.10, 0.05, sign=1.0), model.perturbed(0.10, 0.05, seed=seed)
    q = np.array([0.3, 1.0])
    np.testing.assert_allclose(b.gravity(q), a.gravity(q), rtol=0, atol=1e-9)


def test_perturbed_rejects_bad_fractions(model):
    with pytest.raises(ModelError, match='perturbed'):
        model.perturbed(np.nan, 0.05)
    with pytest.raises(ModelError, match='sign'):
        model.perturbed(0.1, 0.05, sign=0.5)


# -- URDF robots ----------------------------------------------------------------------------
def _assert_spd_over_random_q(m: RobotModel, seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(20):
        M = m.mass_matrix(rng.uniform(-2.0, 2.0, m.dof))
        assert np.array_equal(M, M.T)
        assert np.min(np.linalg.eigvalsh(M)) > 0


def test_panda_from_example_robot_data(panda):
    assert panda.dof == 7
    assert panda.joint_names == tuple(PANDA_JOINTS)
    assert panda.has_tip and panda.tip_frame == 'panda_hand'
    _assert_spd_over_random_q(panda, seed=21)
    np.testing.assert_allclose(panda.effort_limits, [87, 87, 87, 87, 12, 12, 12])
    # the hand hangs above the base at q = 0 (Panda zero pose is straight up)
    x = panda.tip_position(np.zeros(7))
    assert abs(x[0]) < 0.2 and abs(x[1]) < 1e-9 and 0.7 < x[2] < 1.2
    # gravity along -Z by default: the shoulder joint carries torque when the arm leans
    assert abs(panda.gravity([0, 0.8, 0, -1.0, 0, 1.0, 0])[1]) > 1.0


def test_panda_unlisted_joints_are_locked():
    full = RobotModel.from_urdf(resolve_urdf(PANDA['urdf']), tip_frame='panda_hand')
    assert full.dof == 9   # 7 arm joints + 2 fingers
    reduced = RobotModel.from_urdf(resolve_urdf(PANDA['urdf']), tip_frame='panda_hand', joints=PANDA_JOINTS)
    assert reduced.dof == 7


def test_ur5_from_urdf():
    ur5 = RobotModel.from_urdf(resolve_urdf(UR5_URDF), tip_frame='tool0')
    assert ur5.dof == 6
    assert ur5.joint_names[0] == 'shoulder_pan_joint'
    _assert_spd_over_random_q(ur5, seed=22)
    q = np.array([0.1, -1.0, 1.2, -0.5, 0.3, 0.2])
    qdd = np.array([0.5, -0.2, 0.3, 1.0, -1.0, 0.4])
    tau = ur5.inverse_dynamics(q, np.ones(6), qdd)
    np.testing.assert_allclose(ur5.forward_dynamics(q, np.ones(6), tau), qdd, atol=1e-9)


# -- bad descriptions ----------------------------------------------------------------------
def _mutated(fn) -> dict:
    robot = robot_dict()
    fn(robot)
    return robot


BAD_DESCRIPTIONS = {
    'negative mass': (lambda r: r['joint1'].__setitem__('mass', -1.0), 'robot.joint1.mass'),
    'zero mass': (lambda r: r['joint2'].__setitem__('mass', 0.0), 'robot.joint2.mass'),
    'missing mass': (lambda r: r['joint2'].pop('mass'), 'robot.joint2.mass'),
    'non-PD inertia': (lambda r: r['joint1'].__setitem__('inertia', [1.0, 1.0, 1.0, 2.0, 0.0, 0.0]),
                       'robot.joint1.inertia'),
    'negative inertia': (lambda r: r['joint2'].__setitem__('inertia', [0.01, 0.6, -0.6, 0.0, 0.0, 0.0]),
                         'robot.joint2.inertia'),
    'missing inertia': (lambda r: r['joint1'].pop('inertia'), 'robot.joint1.inertia'),
    'unknown joint type': (lambda r: r['joint2'].__setitem__('type', 'spherical'), 'robot.joint2.type'),
    'zero axis': (lambda r: r['joint1'].__setitem__('axis', [0.0, 0.0, 0.0]), 'robot.joint1.axis'),
    'short axis': (lambda r: r['joint1'].__setitem__('axis', [0.0, 1.0]), 'robot.joint1.axis'),
    'NaN com': (lambda r: r['joint2'].__setitem__('com', [float('nan'), 0.0, 0.0]), 'robot.joint2.com'),
    'missing joint': (lambda r: r.pop('joint2'), 'robot.joint2'),
    'negative friction': (lambda r: r['joint1'].__setitem__('friction_viscous', -0.1),
                          'robot.joint1.friction_viscous'),
    'negative payload': (lambda r: r['payload'].__setitem__('mass', -2.5), 'robot.payload.mass'),
    'bad gravity': (lambda r: r.__setitem__('gravity', [0.0, -9.81]), 'robot.gravity'),
    # finite but absurd: M(q) would overflow or lose every digit
    'huge mass': (lambda r: r['joint1'].__setitem__('mass', 1e300),
                  'robot.joint1.mass: must be at most 1e+06'),
    'huge origin': (lambda r: r['joint2'].__setitem__('origin', [1e9, 0.0, 0.0]),
                    'robot.joint2.origin: each'),
    'huge inertia': (lambda r: r['joint1'].__setitem__('inertia', [1e200, 1e200, 1e200, 0.0, 0.0, 0.0]),
                     'robot.joint1.inertia: each value'),
    'huge gravity': (lambda r: r.__setitem__('gravity', [0.0, -1e9, 0.0]), 'robot.gravity: each'),
    'huge friction': (lambda r: r['joint1'].__setitem__('friction_coulomb', 1e12),
                      'robot.joint1.friction_coulomb'),
}


@pytest.mark.parametrize('case', sorted(BAD_DESCRIPTIONS))
def test_bad_description_raises_model_error_naming_the_field(case):
    mutate, field = BAD_DESCRIPTIONS[case]
    with pytest.raises(ModelError, match=re.escape(field)):
        load_model(_mutated(mutate))


def test_urdf_that_does_not_parse(tmp_path):
    with pytest.raises(ModelError, match=re.escape('robot.urdf')):
        RobotModel.from_urdf('<robot name="x"><link name="a"></robot>')
    bad = tmp_path / 'bad.urdf'
    bad.write_text('<robot name="x"><joint name="j" type="revolute"><parent link="nope"/></joint')
    with pytest.raises(ModelError, match=re.escape('robot.urdf')):
        RobotModel.from_urdf(str(bad))
    with pytest.raises(ModelError, match=re.escape('robot.urdf')):
        RobotModel.from_urdf(str(tmp_path / 'missing.urdf'))
    with pytest.raises(ModelError, match=re.escape('robot.urdf')):
        load_model({'urdf': 'example-robot-data:no_such_description/urdf/x.urdf'})


def test_unknown_tip_frame_and_joint():
    with pytest.raises(ModelError, match=re.escape('robot.tip_frame')):
        load_model({**PANDA, 'tip_frame': 'panda_nose'})
    with pytest.raises(ModelError, match=re.escape('robot.joints')):
        load_model({**PANDA, 'joints': PANDA_JOINTS[:6] + ['panda_joint99']})


# -- bad arguments --------------------------------------------------------------------------
GOOD = np.array([0.1, 0.2])


@pytest.mark.parametrize('bad', [np.array([0.1, 0.2, 0.3]), np.array([0.1]), np.array([np.nan, 0.2]),
                                 np.array([0.1, np.inf])], ids=['long', 'short', 'nan', 'inf'])
def test_bad_vectors_raise_value_error_naming_the_argument(model, bad):
    calls = {
        'q': [lambda: model.mass_matrix(bad), lambda: model.gravity(bad), lambda: model.coriolis(bad, GOOD),
              lambda: model.inverse_dynamics(bad, GOOD, GOOD),
              lambda: model.forward_dynamics(bad, GOOD, GOOD),
              lambda: model.forward_kinematics(bad), lambda: model.jacobian(bad),
              lambda: model.jacobian_dot_qd(bad, GOOD)],
        'qd': [lambda: model.coriolis(GOOD, bad), lambda: model.inverse_dynamics(GOOD, bad, GOOD),
               lambda: model.forward_dynamics(GOOD, bad, GOOD), lambda: model.friction(bad),
               lambda: model.jacobian_dot_qd(GOOD, bad)],
        'qdd': [lambda: model.inverse_dynamics(GOOD, GOOD, bad)],
        'tau': [lambda: model.forward_dynamics(GOOD, GOOD, bad)],
    }
    for name, fns in calls.items():
        for fn in fns:
            with pytest.raises(ValueError, match=rf'^{name}:'):
                fn()

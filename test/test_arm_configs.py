"""The URDF arms' params files (config/panda.yaml, config/ur5.yaml): they load, names and
limits come from the URDF, gains are per joint and well inside the 200 Hz sampled stability
limit, and every case stays within the URDF's position, velocity and effort limits."""
from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from scipy.linalg import expm

from robot_control.core.model import RobotModel, resolve_urdf
from robot_control.core.plant import Plant
from robot_control.core.simulate import simulate
from robot_control.core.trajectory import CartesianViaPoints, JointViaPoints
from robot_control.core.validation import ConfigError
from robot_control.params import schema
from robot_control.params.config import (
    build_law,
    build_model,
    build_trajectory,
    case_duration,
    estimate_model,
    load_params,
)

CONFIG = Path(__file__).resolve().parents[1] / 'config'
ARMS = {'panda': ('panda_description/urdf/panda.urdf', 'panda_hand_tcp', 7),
        'ur5': ('ur_description/urdf/ur5_robot.urdf', 'tool0', 6)}
DT = 0.005
#: Peak desired speed and model torque along a case, as fractions of the URDF's limits.
SPEED_MARGIN, EFFORT_MARGIN = 0.6, 0.5


@pytest.fixture(scope='module', params=sorted(ARMS))
def arm(request: pytest.FixtureRequest) -> tuple[str, dict, RobotModel]:
    params = load_params(CONFIG / f'{request.param}.yaml')
    return request.param, params, build_model(params)


def _pin_urdf(name: str, joints: tuple[str, ...]) -> pin.Model:
    """Pinocchio's own model of the URDF, the other joints locked at 0."""
    m = pin.buildModelFromUrdf(resolve_urdf(f'example-robot-data:{ARMS[name][0]}'))
    lock = [m.getJointId(n) for n in m.names[1:] if n not in joints]
    return pin.buildReducedModel(m, lock, pin.neutral(m)) if lock else m


def _states(params: dict, model: RobotModel, case: str, step: float = DT) -> list:
    tr = build_trajectory(params, model, case)
    return [tr.sample(t) for t in np.arange(0.0, case_duration(params, case) + 1e-9, step)]


def _rho(minv: np.ndarray, kp: np.ndarray, kv: np.ndarray) -> float:
    """Spectral radius of q'' = M^-1 tau, tau = -Kp q - Kv q' sampled and held every DT."""
    n = len(kp)
    a = np.zeros((3 * n, 3 * n))
    a[:n, n:2 * n], a[n:2 * n, 2 * n:] = np.eye(n), minv
    e = expm(a * DT)
    ad, bd = e[:2 * n, :2 * n], e[:2 * n, 2 * n:]
    return float(max(abs(np.linalg.eigvals(ad - bd @ np.hstack([np.diag(kp), np.diag(kv)])))))


def test_params_files_pass_the_schema(arm):
    schema.check_params_file(CONFIG / f'{arm[0]}.yaml')


def test_names_limits_and_tip_come_from_the_urdf(arm):
    name, params, model = arm
    assert 'urdf' in params['robot'] and model.description is None  # built from the URDF, no YAML chain
    assert model.dof == ARMS[name][2] and model.tip_frame == ARMS[name][1] and model.has_tip
    ref = _pin_urdf(name, model.joint_names)
    assert model.joint_names == tuple(ref.names[1:])
    np.testing.assert_array_equal(model.effort_limits, ref.effortLimit)
    np.testing.assert_array_equal(model.velocity_limits, ref.velocityLimit)
    np.testing.assert_array_equal(model.position_lower, ref.lowerPositionLimit)
    np.testing.assert_array_equal(model.position_upper, ref.upperPositionLimit)
    assert np.all(np.isfinite(model.velocity_limits)) and np.all(model.position_lower < model.position_upper)
    np.testing.assert_array_equal(params['robot']['gravity'], [0.0, 0.0, -9.81])  # the URDF's -Z
    # total mass: the URDF's <inertial><mass> (read here as XML) of every link that a joint
    # moves, not the base (the root, and what is fixed to it: the world carries those)
    import xml.etree.ElementTree as ET
    root = ET.parse(resolve_urdf(f'example-robot-data:{ARMS[name][0]}')).getroot()
    mass = {ln.get('name'): sum(float(m.get('value')) for m in ln.iter('mass'))
            for ln in root.findall('link')}
    joints = [(j.find('parent').get('link'), j.find('child').get('link'), j.get('type'))
              for j in root.findall('joint')]   # (not a transmission's)
    (base,) = set(mass) - {c for _, c, _ in joints}
    fixed = {base}
    while grown := {c for p_, c, t in joints if p_ in fixed and t == 'fixed'} - fixed:
        fixed |= grown
    urdf_mass = sum(m for ln, m in mass.items() if ln not in fixed)
    assert urdf_mass > 10.0 and abs(model.total_mass - urdf_mass) < 1e-9 * urdf_mass, sorted(fixed)
    assert abs(model.total_mass - pin.computeTotalMass(ref)) < 1e-9 * urdf_mass
    q = np.random.default_rng(3).uniform(model.position_lower, model.position_upper)
    np.testing.assert_allclose(model.gravity(q), pin.computeGeneralizedGravity(ref, ref.createData(), q),
                               atol=1e-12)


def test_gains_are_per_joint_and_well_inside_the_sampled_limit(arm):
    """Computed torque: unit double integrators, gain margin > 5 (Kv dt < 0.4 of the limit 2).
    pd: Kp J, Kv J on the real coupled inertia; the sampled loop stays stable with the gains
    doubled at every state of every case."""
    _, params, model = arm
    ct, pd = build_law(params, model, 'computed_torque').gains, build_law(params, model, 'pd').gains
    assert ct.kp.shape == (model.dof,) and pd.kp.shape == (model.dof,)
    inertia = np.asarray(params['controller']['joint_inertia'])
    np.testing.assert_allclose(pd.kp, ct.kp * inertia)
    np.testing.assert_allclose(pd.kv, ct.kv * inertia)
    np.testing.assert_array_equal(build_law(params, model, 'pd_gravity').gains.kp, pd.kp)
    assert np.all(ct.kv * DT < 0.4) and np.all(ct.kp * DT**2 / 2 < ct.kv * DT)
    assert _rho(np.eye(model.dof) * 1.1 * 5, ct.kp, ct.kv) < 1.0  # 10 % mass error, then 5x
    qs = [sp.q for case in ('via', 'line') for sp in _states(params, model, case, 0.1)]
    assert max(_rho(np.linalg.inv(model.mass_matrix(q)), 2 * pd.kp, 2 * pd.kv) for q in qs) < 1.0


@pytest.mark.parametrize('case,kind', [('via', JointViaPoints), ('via_fast', JointViaPoints),
                                       ('line', CartesianViaPoints), ('line_fast', CartesianViaPoints)])
def test_cases_are_within_the_urdf_limits(arm, case, kind):
    _, params, model = arm
    assert isinstance(build_trajectory(params, model, case), kind)
    sps = _states(params, model, case)
    q, qd = np.array([s.q for s in sps]), np.array([s.qd for s in sps])
    tau = np.array([model.inverse_dynamics(s.q, s.qd, s.qdd) for s in sps])
    assert np.all(q > model.position_lower) and np.all(q < model.position_upper)
    assert np.all(np.abs(qd) < SPEED_MARGIN * model.velocity_limits), \
        np.abs(qd).max(0) / model.velocity_limits
    assert np.all(np.abs(tau) < EFFORT_MARGIN * model.effort_limits), np.abs(tau).max(0) / model.effort_limits
    start = build_trajectory(params, model, 'via').sample(0.0).q
    np.testing.assert_allclose(q[0], start, atol=1e-3)  # every case starts at the same pose
    np.testing.assert_allclose(q[-1], q[0], atol=1e-9)   # out and back


@pytest.mark.parametrize('case', ['line', 'line_fast'])
def test_cartesian_case_is_a_straight_tip_line(arm, case):
    _, params, model = arm
    tr = build_trajectory(params, model, case)
    pts = np.asarray(params['trajectory']['cases'][case]['points']).reshape(-1, 3)
    for t in np.linspace(0.0, tr.duration / 2, 9):  # the first segment
        x = model.tip_position(tr.sample(t).q)
        u = (x - pts[0]) @ (pts[1] - pts[0]) / np.sum((pts[1] - pts[0])**2)
        np.testing.assert_allclose(x, pts[0] + u * (pts[1] - pts[0]), atol=1e-9)


def test_computed_torque_offline_stays_within_limits(arm):
    """The 2 s joint case with the 10 %/5 % model error: no saturation, no limit hit."""
    _, params, model = arm
    law = build_law(params, estimate_model(params, model, mass=0.10, com=0.05), 'computed_torque')
    res = simulate(model, law, build_trajectory(params, model, 'via_fast'), 2.0, rate_hz=200.0, substeps=10)
    assert res.saturations == 0
    assert np.all((res.q > model.position_lower) & (res.q < model.position_upper))
    assert np.all(np.abs(res.qd) < model.velocity_limits)
    assert np.max(np.abs(res.q_d - res.q)) < 5e-3


def test_plant_counts_steps_beyond_the_urdf_limits(arm):
    _, params, model = arm
    q0 = build_trajectory(params, model, 'via').sample(0.0).q
    plant = Plant(model, q0, substeps=2)
    plant.step(model.gravity(q0), DT)  # held against gravity: nowhere near a limit
    assert (plant.position_limit_steps, plant.velocity_limit_steps) == (0, 0)
    qd0 = np.zeros(model.dof)
    qd0[0] = 1.5 * model.velocity_limits[0]
    plant = Plant(model, model.position_upper - 1e-4, qd0, substeps=2)
    plant.step(np.zeros(model.dof), DT)
    assert plant.position_limit_steps == 1 and plant.velocity_limit_steps == 1


def test_a_case_mapping_is_checked_key_by_key():
    params = load_params(CONFIG / 'panda.yaml')
    bad = copy.deepcopy(params)
    bad['trajectory']['cases']['line']['knd'] = 'cartesian'
    with pytest.raises(ConfigError, match='trajectory.cases.line.knd: unknown parameter'):
        schema.check_params({'trajectory': bad['trajectory']})
    bad = copy.deepcopy(params)
    bad['trajectory']['cases']['line']['kind'] = 'spline'
    with pytest.raises(ConfigError,
                       match='trajectory.cases.line.kind: expected a string, one of joint, cartesian'):
        schema.check_params({'trajectory': bad['trajectory']})
    bad = copy.deepcopy(params)
    del bad['trajectory']['cases']['line']['duration']
    with pytest.raises(ConfigError, match='trajectory.cases.line.duration: missing'):
        case_duration(bad, 'line')


def test_robot_description_text_builds_the_same_model_as_the_urdf_file(arm):
    """The `robot_description` convention: the URDF's text as a parameter, not its path."""
    name, params, model = arm
    text = Path(resolve_urdf(f'example-robot-data:{ARMS[name][0]}')).read_text()
    robot = {k: v for k, v in params['robot'].items() if k != 'urdf'}
    other = build_model({**params, 'robot': robot, 'robot_description': text})
    assert other.joint_names == model.joint_names and other.tip_frame == model.tip_frame
    q = np.random.default_rng(5).uniform(model.position_lower, model.position_upper)
    np.testing.assert_array_equal(other.gravity(q), model.gravity(q))
    np.testing.assert_array_equal(other.mass_matrix(q), model.mass_matrix(q))

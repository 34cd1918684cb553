"""The servo hardware in the plant (robot_control/core/servo.py, Plant(servo=...)) and the lecture's
reference shaping for it (control.ServoReference), offline.

- On a single joint without gravity, friction, lash or voltage limit, the plant's closed loop
  with a plain reference is the linear servo model J theta'' + (b + g Kv) theta' + g Kp theta
  = g Kp theta* (g = N Kt / R, b = N^2 Kt^2 / R, J = link + N^2 J_m): exactly its zero-order-
  hold discretisation at the servo's rate, and the continuous model as that rate grows.
- On the five-axis case, shaping reduces the max error: plain > PD-equivalent > model-based
  on joints 1-3 (the lecture's 5 deg -> 2 deg on joint 1).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from robot_control.core.laws import ServoReference
from robot_control.core.model import RobotModel
from robot_control.core.plant import Plant
from robot_control.core.servo import ServoDrive, dead_zone
from robot_control.core.simulate import simulate
from robot_control.core.trajectory import Setpoint
from robot_control.core.validation import ConfigError
from robot_control.params.config import (
    build_law,
    build_model,
    build_servo,
    build_trajectory,
    estimate_model,
    load_params,
    servo_from_params,
)

FIVE_AXIS = 'config/five_axis.yaml'
IZZ = 0.05  # kg m^2: the link about its (vertical) axis, CG on the axis: M is constant


def one_joint() -> RobotModel:
    return RobotModel.from_robot_section({
        'joints': ['j'], 'gravity': [0.0, 0.0, -9.81],  # along the axis: no gravity torque
        'j': {'type': 'revolute', 'origin': [0, 0, 0], 'axis': [0, 0, 1], 'mass': 1.0, 'com': [0, 0, 0.1],
              'inertia': [0.01, 0.01, IZZ, 0, 0, 0]}})


def drive(**kw: float) -> ServoDrive:
    v = dict(kp=40.0, kv=2.0, motor_constant=0.05, resistance=1.5, gear_ratio=100.0, rotor_inertia=3e-5,
             backlash=0.0, voltage_limit=1e9)
    v.update(kw)
    return ServoDrive(**{k: np.array([x]) for k, x in v.items()})


def linear_servo(d: ServoDrive) -> tuple[np.ndarray, np.ndarray, float]:
    """Open loop x' = A x + B V of x = [theta, theta'], and the inertia J it moves."""
    J = IZZ + float(d.reflected_inertia[0])
    g, b = float(d.torque_per_volt[0]), float(d.back_emf_damping[0])
    return np.array([[0.0, 1.0], [0.0, -b / J]]), np.array([0.0, g / J]), J


def run_plant(d: ServoDrive, reference: float, steps: int, substeps: int, dt: float = 0.005) -> np.ndarray:
    plant = Plant(one_joint(), [0.0], substeps=substeps, servo=d)
    out = [np.array([0.0, 0.0])]
    for _ in range(steps):
        plant.step([reference], dt)
        out.append(np.array([plant.q[0], plant.qd[0]]))
    return np.array(out)


def test_plain_reference_equals_the_zoh_linear_servo_model() -> None:
    d, substeps, dt, r = drive(), 10, 0.005, 0.1
    A, B, _ = linear_servo(d)
    h = dt / substeps
    # exact zero-order hold over a substep: [x; V] -> expm([[A, B], [0, 0]] h)
    aug = np.zeros((3, 3))
    aug[:2, :2], aug[:2, 2] = A, B
    E = expm(aug * h)
    Phi, Gam = E[:2, :2], E[:2, 2]
    x, ref = np.zeros(2), []
    for _ in range(200 * substeps):
        V = d.kp[0] * (r - x[0]) - d.kv[0] * x[1]   # the legacy servo, sampled every substep
        x = Phi @ x + Gam * V
        ref.append(x.copy())
    expected = np.array(ref)[substeps - 1::substeps]
    got = run_plant(d, r, 200, substeps)[1:]
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9)
    assert abs(got[-1, 0] - r) < 0.005 * r   # and it settles on the reference (no gravity, no friction)


def test_plain_reference_approaches_the_continuous_servo_model() -> None:
    """J theta'' + (b + g Kv) theta' + g Kp theta = g Kp r, from rest: the step response."""
    d, r, dt, steps = drive(), 0.1, 0.005, 100
    _, _, J = linear_servo(d)
    g, b = float(d.torque_per_volt[0]), float(d.back_emf_damping[0])
    wn2, two_zw = g * d.kp[0] / J, (b + g * d.kv[0]) / J
    Acl = np.array([[0.0, 1.0], [-wn2, -two_zw]])
    t = np.arange(steps + 1) * dt
    exact = np.array([r + (expm(Acl * tk) @ np.array([-r, 0.0]))[0] for tk in t])
    errs = [np.max(np.abs(run_plant(d, r, steps, s)[:, 0] - exact)) for s in (10, 100)]
    assert errs[1] < 2e-4 * r and errs[1] < errs[0] / 5, errs   # first order in the servo's period


def test_lash_voltage_limit_and_back_emf() -> None:
    np.testing.assert_allclose(dead_zone(np.array([-0.3, -0.1, 0.0, 0.05, 0.2]), np.full(5, 0.2)),
                               [-0.2, 0.0, 0.0, 0.0, 0.1], atol=1e-15)
    d = drive(backlash=0.02, voltage_limit=12.0)
    v, sat = d.voltage(np.array([0.005]), np.zeros(1), np.zeros(1))   # inside the lash: no voltage
    assert v[0] == 0.0 and not sat
    v, sat = d.voltage(np.array([1.0]), np.zeros(1), np.zeros(1))
    assert v[0] == 12.0 and sat
    # the motor chart inverted: the voltage for a torque at a speed gives that torque back
    tau, qd = np.array([3.0]), np.array([0.4])
    np.testing.assert_allclose(d.joint_torque(d.model_voltage(tau, qd), qd), tau)
    # a reference inside the lash leaves the joint where it is; the plant counts saturated steps
    plant = Plant(one_joint(), [0.0], substeps=10, servo=d)
    plant.step([0.009], 0.005)
    assert plant.q[0] == 0.0 and not plant.saturated
    plant.step([1.0], 0.005)
    assert plant.saturated and plant.voltage[0] < 12.0 + 1e-12


def test_bad_servo_parameters_and_commands() -> None:
    with pytest.raises(ConfigError, match='servo.resistance'):
        drive(resistance=0.0)
    with pytest.raises(ConfigError, match='servo.backlash'):
        drive(backlash=-1e-3)
    params = load_params(FIVE_AXIS)
    params['servo'] = dict(params['servo'], gear_ratio=[100.0])
    with pytest.raises(ConfigError, match='servo.gear_ratio: expected 5'):
        servo_from_params(params, 5)
    params['servo'] = dict(params['servo'], gear_ration=[1.0] * 5)
    with pytest.raises(ConfigError, match='servo.gear_ration: unknown key'):
        servo_from_params(params, 5)
    with pytest.raises(ConfigError, match='servo: missing section'):
        servo_from_params({}, 5)
    plant = Plant(one_joint(), [0.0], servo=drive())
    for bad in ([math.nan], [0.0, 0.0], []):
        with pytest.raises(ValueError, match='reference'):
            plant.step(bad, 0.005)
    assert plant.q[0] == 0.0 and plant.qd[0] == 0.0


def test_shaped_references_are_the_lectures() -> None:
    params = load_params(FIVE_AXIS)
    model = build_model(params)
    d = servo_from_params(params, 5)
    sp = Setpoint(0.3, np.array([0.1, 0.2, -1.4, 3.1, 0.05]), np.array([0.3, 0.4, 0.2, 0.0, 0.0]),
                  np.array([1.0, -0.5, 0.3, 0.0, 0.2]))
    refs = {n: ServoReference(model, d, n).update(0.3, sp.q, sp.qd, sp)
            for n in ('servo_plain', 'servo_pd_equivalent', 'servo_model_based')}
    np.testing.assert_array_equal(refs['servo_plain'], sp.q)
    np.testing.assert_allclose(refs['servo_pd_equivalent'], sp.q + sp.qdd / d.kp + d.kv / d.kp * sp.qd)
    tau_mdl = model.mass_matrix(sp.q) @ sp.qdd + model.coriolis(sp.q, sp.qd) + model.gravity(sp.q)
    v_mdl = (tau_mdl * d.resistance / (d.gear_ratio * d.motor_constant)
             + d.gear_ratio * d.motor_constant * sp.qd)
    np.testing.assert_allclose(refs['servo_model_based'], refs['servo_pd_equivalent'] + v_mdl / d.kp,
                               atol=1e-12)


def test_reference_shaping_reduces_the_five_axis_error() -> None:
    params = dict(load_params(FIVE_AXIS), plant={**load_params(FIVE_AXIS)['plant'], 'mode': 'servo'})
    true = build_model(params)
    servo = build_servo(params, true.dof)
    est = estimate_model(params, true)   # the 10 % / 5 % "CAD model" error of the config
    traj = build_trajectory(params, true, 'experiment')
    err = {}
    for law in ('servo_plain', 'servo_pd_equivalent', 'servo_model_based'):
        res = simulate(true, build_law(params, est, law), traj, servo=servo)
        err[law] = np.degrees(np.max(np.abs(res.q - res.q_d), axis=0))
    for j in range(3):   # joints 1-3: each step of shaping helps
        assert err['servo_plain'][j] > err['servo_pd_equivalent'][j] > err['servo_model_based'][j], err
    assert err['servo_model_based'][0] < 0.7 * err['servo_pd_equivalent'][0], err


def test_laws_and_plant_modes_must_match(tmp_path) -> None:
    from robot_control.launch.runner import RunOptions, command_topic, run, run_plant_mode
    from robot_control.params.config import check_law_mode, plant_mode
    check_law_mode('servo_model_based', 'servo')
    check_law_mode('computed_torque', 'effort')
    with pytest.raises(ConfigError, match='servo_plain commands positions: it needs plant.mode servo'):
        check_law_mode('servo_plain', 'effort')
    with pytest.raises(ConfigError, match='pd commands efforts; plant.mode servo'):
        check_law_mode('pd', 'servo')
    with pytest.raises(ConfigError, match='plant.mode: expected one of effort, servo'):
        plant_mode({'plant': {'mode': 'torque'}})
    # the runner picks the servo plant for a servo law, and its topic
    opts = RunOptions(config=FIVE_AXIS, law='servo_pd_equivalent', case='experiment')
    assert run_plant_mode(opts) == 'servo' and command_topic(opts) == 'position_controller/commands'
    assert command_topic(RunOptions(config=FIVE_AXIS, law='pd')) == 'effort_controller/commands'
    # a params file that asks for the servo plant with an effort law: refused before any process
    cfg = tmp_path / 'servo_effort.yaml'
    text = open(FIVE_AXIS).read().replace('      substeps: 10\n', '      substeps: 10\n      mode: servo\n')
    cfg.write_text(text)
    with pytest.raises(ConfigError, match='computed_torque commands efforts'):
        run(RunOptions(config=cfg, law='computed_torque', case='experiment', bag=tmp_path / 'bag'))
    assert not (tmp_path / 'bag').exists()


def test_servo_schema_ranges() -> None:
    from robot_control.params import schema
    schema.check_params_file(FIVE_AXIS)   # the shipped servo section is in range
    for name, value, hint in (('servo.gear_ratio', [100.0, 100.0, 100.0, 50.0, -1.0], 'servo.gear_ratio'),
                              ('servo.backlash', [0.0, 0.0, 0.0, 0.0, 1.0], 'servo.backlash'),
                              ('plant.mode', 'torque', 'plant.mode')):
        with pytest.raises(ConfigError, match=hint.replace('.', r'\.')):
            schema.check_flat({name: value})


def test_safe_action_efforts_in_servo_mode_leave_the_motor_at_zero_volts() -> None:
    """step_effort (the plant's zero_effort / damping safe actions): the amplifier gives 0 V, so
    a moving joint is braked by its motor's back-EMF alone, b = N^2 Kt^2 / R, with J = link + N^2 J_m."""
    d = drive()
    _, _, J = linear_servo(d)
    b = float(d.back_emf_damping[0])
    plant = Plant(one_joint(), [0.0], qd0=[1.0], substeps=10, servo=d)
    plant.step_effort([0.0], 0.005)
    assert plant.voltage[0] == 0.0 and plant.applied[0] == 0.0 and not plant.saturated
    assert plant.qd[0] == pytest.approx(math.exp(-b / J * 0.005), rel=1e-9)   # x' = -b/J x, exactly
    plant.step_effort([-0.5], 0.005)   # the damping action's effort adds to the back-EMF's
    assert plant.qd[0] < math.exp(-b / J * 0.01)


def test_the_study_is_a_robot_control_study() -> None:
    from robot_control.cli.main import build_parser
    a = build_parser().parse_args(['study', 'five_axis_servo', '--bags', 'b', '--no-plots'])
    assert a.name == 'five_axis_servo' and a.bags == 'b'
    from robot_control.studies.servo import run_servo_study
    with pytest.raises(ValueError, match='laws must be some of'):
        run_servo_study(laws=['computed_torque'])

"""Why computed torque left 7.28 deg on the five-axis arm's joint 5 (issue 10), offline.

The file's gains were the legacy servo's, chosen for V = Kp e - Kv thetadot acting on the real
joint inertia (w 4.9 rad/s, zeta 0.2 on joint 5: Kp 24.01 N m/rad, Kv 1.96 N m s/rad over
M55 = 0.019 kg m^2, a 35.5 rad/s loop). Computed torque reads the same numbers as gains on a
unit inertia (Kp 24.01 s^-2): a 4.9 rad/s loop, 53x softer. At the via point the gripper and
part hang out level (G5 0.83 N m); the 10 %/5 % model error leaves 0.098 N m of it, 3.15
rad/s^2 through M^-1, and that over Kp 24.01 is a 7.5 deg deflection. Not saturation, not
friction, not the sampling limit. Fixed by stating the gains per unit inertia with
controller.joint_inertia (the servo laws get exactly their old Kp, Kv back).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from robot_control.core.model import RobotModel
from robot_control.core.simulate import simulate
from robot_control.params.config import (
    build_law,
    build_model,
    build_trajectory,
    estimate_model,
    load_params,
    with_changes,
)

FIVE_AXIS = Path(__file__).resolve().parents[1] / 'config' / 'five_axis.yaml'
#: The gains as they were on main: servo gains, no joint_inertia.
OLD_GAINS = {'controller.natural_frequency': [12.0, 20.0, 16.0, 4.9, 4.9],
             'controller.damping_ratio': [2.0, 2.0, 1.5, 0.2, 0.2]}


def _old(params: dict) -> dict:
    out = with_changes(params, OLD_GAINS)
    out['controller'].pop('joint_inertia', None)
    return out


def _ct_errors_deg(params: dict, model: RobotModel | None = None, mass: float = 0.10, com: float = 0.05):
    true = model if model is not None else build_model(params)
    law = build_law(params, estimate_model(params, true, mass=mass, com=com), 'computed_torque')
    r = simulate(true, law, build_trajectory(params, true, 'experiment'), 4.0, rate_hz=200.0, substeps=10)
    return np.degrees(np.max(np.abs(r.q_d - r.q), axis=0)), r.saturations, law


@pytest.fixture(scope='module')
def params() -> dict:
    return load_params(FIVE_AXIS)


def test_old_gains_reproduce_the_issue_and_rule_out_saturation_friction_and_sampling(params):
    err, sat, law = _ct_errors_deg(_old(params))
    assert 7.0 < err[4] < 7.6 and sat == 0          # the issue's 7.28 deg, no saturation
    assert law.gains.kv[4] * 0.005 < 0.02            # Kv dt 0.0098: nowhere near the sampled limit 2
    true = build_model(params)
    d = true.description
    from dataclasses import replace
    frictionless = RobotModel.from_description(replace(d, joints=tuple(
        replace(j, friction_viscous=0.0, friction_coulomb=0.0) for j in d.joints)))
    assert _ct_errors_deg(_old(params), frictionless)[0][4] > 6.0   # friction is not it
    assert _ct_errors_deg(_old(params), mass=0.0, com=0.0)[0][4] < 1.5  # the model error is


def test_the_quasi_static_deflection_explains_the_figure(params):
    true = build_model(params)
    est = true.perturbed(0.10, 0.05, 1.0)
    q = build_trajectory(params, true, 'experiment').sample(2.0).q   # the via point, at rest
    residual = np.linalg.solve(true.mass_matrix(q), est.gravity(q) - true.gravity(q))
    assert abs(true.gravity(q)[4]) == pytest.approx(0.83, abs=0.01)
    assert np.degrees(abs(residual[4]) / 4.9**2) == pytest.approx(7.28, rel=0.05)


def test_unit_inertia_gains_fix_joint_5_and_keep_the_servo_gains(params):
    err, sat, law = _ct_errors_deg(params)
    assert err[4] < 0.3 and sat == 0
    assert np.all(err[:3] < 0.7)                     # joints 1-3 as before (0.02 / 0.42 / 0.60 deg)
    assert np.all(law.gains.kv * 0.005 < 0.75)       # still well inside the sampled limit
    true = build_model(params)
    for name in ('reference_shaping', 'reference_shaping_model'):
        new, old = build_law(params, true, name).gains, build_law(_old(params), true, name).gains
        np.testing.assert_allclose(new.kp, old.kp, rtol=1e-8)
        np.testing.assert_allclose(new.kv, old.kv, rtol=1e-8)

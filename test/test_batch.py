"""The batched closed-form 2R (robot_control.core.batch) against Pinocchio's model, and the
control laws on it against the same laws on RobotModel, for random states and estimates."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from robot_control.core.batch import PlanarTwoLinkBatch
from robot_control.core.model import ModelError, RobotModel
from robot_control.core.trajectory import Setpoint
from robot_control.params.config import build_law, build_model, load_params

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'lecture_2r.yaml'
RUNS = 6


@pytest.fixture(scope='module')
def setting():
    params = load_params(CONFIG)
    desc = build_model(params).description
    rng = np.random.default_rng(7)
    descs = [desc.perturbed(rng.uniform(-0.3, 0.3, 2), rng.uniform(-0.3, 0.3, 2), 1.0) for _ in range(RUNS)]
    q, qd, qdd = (rng.uniform(-3, 3, (RUNS, 2)) for _ in range(3))
    return (params, descs, [RobotModel.from_description(d) for d in descs], PlanarTwoLinkBatch(descs),
            q, qd, qdd)


def test_dynamics_and_kinematics_equal_pinocchio(setting):
    _, _, models, batch, q, qd, qdd = setting
    tau = 100.0 * qdd
    pairs = [
        ('M', batch.mass_matrix(q), lambda m, i: m.mass_matrix(q[i])),
        ('C', batch.coriolis(q, qd), lambda m, i: m.coriolis(q[i], qd[i])),
        ('G', batch.gravity(q), lambda m, i: m.gravity(q[i])),
        ('rnea', batch.inverse_dynamics(q, qd, qdd), lambda m, i: m.inverse_dynamics(q[i], qd[i], qdd[i])),
        ('aba', batch.forward_dynamics(q, qd, tau), lambda m, i: m.forward_dynamics(q[i], qd[i], tau[i])),
        ('tip', batch.tip_position(q), lambda m, i: m.tip_position(q[i])),
        ('J', batch.jacobian(q), lambda m, i: m.jacobian(q[i])),
        ('Jdot qd', batch.jacobian_dot_qd(q, qd), lambda m, i: m.jacobian_dot_qd(q[i], qd[i])),
    ]
    for name, got, ref in pairs:
        for i, m in enumerate(models):
            np.testing.assert_allclose(got[i], ref(m, i), rtol=0, atol=1e-9, err_msg=name)


def test_one_state_broadcasts_over_runs(setting):
    """A desired state (n,) against every run's model, as the laws use it."""
    _, _, models, batch, q, _, _ = setting
    M = batch.mass_matrix(q[0])
    assert M.shape == (RUNS, 2, 2)
    for i, m in enumerate(models):
        np.testing.assert_allclose(M[i], m.mass_matrix(q[0]), atol=1e-9)


def test_payload_off_axis_friction_and_offsets():
    """A chain with CG and joint offsets off the link line, a payload and friction."""
    desc = build_model(load_params(CONFIG)).description
    from dataclasses import replace
    j1, j2 = desc.joints
    other = replace(desc,
                    joints=(replace(j1, com=np.array([0.5, 0.1, 0.2]), origin=np.array([0.1, -0.2, 0.3]),
                                          friction_viscous=2.0, friction_coulomb=1.0),
                                  replace(j2, com=np.array([0.3, -0.05, 0.0]),
                                          origin=np.array([0.9, 0.1, 0.0]),
                                          friction_viscous=1.0, friction_coulomb=0.5)),
                    gravity=np.array([1.0, -9.0, 0.5]), tip=np.array([1.0, 0.1, 0.05]))
    model, batch = RobotModel.from_description(other), PlanarTwoLinkBatch.of(other)
    rng = np.random.default_rng(3)
    for _ in range(5):
        q, qd, a = rng.uniform(-2, 2, 2), rng.uniform(-2, 2, 2), rng.uniform(-2, 2, 2)
        np.testing.assert_allclose(batch.inverse_dynamics(q, qd, a)[0], model.inverse_dynamics(q, qd, a),
                                   atol=1e-9)
        np.testing.assert_allclose(batch.forward_dynamics(q, qd, a)[0], model.forward_dynamics(q, qd, a),
                                   atol=1e-9)
        np.testing.assert_allclose(batch.tip_position(q)[0], model.tip_position(q), atol=1e-12)
        np.testing.assert_allclose(batch.jacobian_dot_qd(q, qd)[0], model.jacobian_dot_qd(q, qd), atol=1e-9)


def test_laws_on_the_batch_equal_one_at_a_time(setting):
    params, _, models, batch, q, qd, qdd = setting
    sp = Setpoint(0.0, q[0] + 0.01, qd[0], qdd[0])
    for name in ('pd', 'pd_gravity', 'feedforward', 'computed_torque', 'cartesian_computed_torque'):
        tau, sat = build_law(params, batch, name).update_batch(0.0, q, qd, sp)
        for i, m in enumerate(models):
            one = build_law(params, m, name)
            np.testing.assert_allclose(tau[i], one.update(0.0, q[i], qd[i], sp), rtol=1e-12, atol=1e-9,
                                       err_msg=name)
            assert bool(sat[i]) == one.last_saturated


def test_refuses_a_non_planar_chain():
    desc = build_model(
        load_params(Path(__file__).resolve().parents[1] / 'config' / 'five_axis.yaml')).description
    with pytest.raises(ModelError, match='two revolute joints'):
        PlanarTwoLinkBatch.of(desc)

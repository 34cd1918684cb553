"""The RK4 plant: energy bookkeeping and input rejection."""
from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
from support import oracle_2r as oracle

from robot_control.core.model import RobotModel
from robot_control.core.plant import Plant
from robot_control.params.config import load_model, load_params

LECTURE_YAML = Path(__file__).resolve().parents[1] / 'config' / 'lecture_2r.yaml'
RATE_HZ, SUBSTEPS, SECONDS = 200.0, 10, 10.0


@pytest.fixture(scope='module')
def model() -> RobotModel:
    return load_model(LECTURE_YAML)


def energy(q: np.ndarray, qd: np.ndarray) -> float:
    return oracle.kinetic(oracle.LECTURE, q, qd) + oracle.potential(oracle.LECTURE, q)


def test_oracle_potential_is_the_models_gravity(model):
    # G = dV/dq ties the oracle's potential to the model being integrated
    h = 1e-6
    for q in ([0.0, 0.3], [1.2, -2.0], [-2.5, 0.7]):
        q = np.array(q)
        grad = [(oracle.potential(oracle.LECTURE, q + h * e) - oracle.potential(oracle.LECTURE,
                                                                                q - h * e)) / (2 * h)
                for e in np.eye(2)]
        np.testing.assert_allclose(model.gravity(q), grad, rtol=0, atol=1e-6)


def test_unforced_frictionless_plant_conserves_total_energy(model):
    plant = Plant(model, [0.0, 0.3], [0.0, 0.0], substeps=SUBSTEPS)
    dt = 1.0 / RATE_HZ
    e0 = energy(plant.q, plant.qd)
    drift, kinetic_max = 0.0, 0.0
    for _ in range(int(SECONDS * RATE_HZ)):
        plant.step(np.zeros(2), dt)
        drift = max(drift, abs(energy(plant.q, plant.qd) - e0))
        kinetic_max = max(kinetic_max, oracle.kinetic(oracle.LECTURE, plant.q, plant.qd))
    assert kinetic_max > 100.0          # the arm really falls and swings (gravity does work)
    assert drift < 1e-6                 # J; RK4 at h = 0.5 ms gives ~3e-9


def test_viscous_friction_only_dissipates():
    robot = copy.deepcopy(load_params(LECTURE_YAML)['robot'])
    for name in robot['joints']:
        robot[name]['friction_viscous'] = 2.0
    plant = Plant(load_model(robot), [0.0, 0.3], substeps=SUBSTEPS)
    e = [energy(plant.q, plant.qd)]
    for _ in range(400):
        plant.step(np.zeros(2), 1.0 / RATE_HZ)
        e.append(energy(plant.q, plant.qd))
    assert np.all(np.diff(e) < 1e-9)
    assert e[0] - e[-1] > 1.0


@pytest.mark.parametrize('tau', [[np.nan, 0.0], [0.0, np.inf], [1.0], [1.0, 2.0, 3.0]],
                         ids=['nan', 'inf', 'short', 'long'])
def test_rejects_bad_torque_without_changing_state(model, tau):
    plant = Plant(model, [0.2, -0.4], [0.5, -1.0])
    plant.step([10.0, -5.0], 0.005)
    q, qd, applied = plant.q.copy(), plant.qd.copy(), plant.applied.copy()
    with pytest.raises(ValueError, match=r'^tau:'):
        plant.step(tau, 0.005)
    assert (np.array_equal(plant.q, q) and np.array_equal(plant.qd, qd)
            and np.array_equal(plant.applied, applied))
    # still usable afterwards
    plant.step([0.0, 0.0], 0.005)
    assert not np.array_equal(plant.q, q)


def test_rejects_bad_dt_and_construction(model):
    plant = Plant(model, [0.2, -0.4])
    q = plant.q.copy()
    for dt in (0.0, -0.005, np.nan):
        with pytest.raises(ValueError, match=r'^dt:'):
            plant.step([0.0, 0.0], dt)
    assert np.array_equal(plant.q, q)
    with pytest.raises(ValueError, match=r'^q0:'):
        Plant(model, [0.0, np.nan])
    with pytest.raises(ValueError, match=r'^qd0:'):
        Plant(model, [0.0, 0.0], [1.0])
    with pytest.raises(ValueError, match=r'^substeps:'):
        Plant(model, [0.0, 0.0], substeps=0)


def test_torque_is_clipped_at_the_effort_limits(model):
    plant = Plant(model, [0.0, 0.0], effort_limits=np.array([50.0, 20.0]))
    plant.step([500.0, -500.0], 0.005)
    np.testing.assert_array_equal(plant.applied, [50.0, -20.0])
    ref = Plant(model, [0.0, 0.0], effort_limits=np.array([50.0, 20.0]))
    ref.step([50.0, -20.0], 0.005)
    np.testing.assert_array_equal(plant.q, ref.q)

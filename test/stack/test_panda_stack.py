"""The Panda (7 joints, from its URDF) through the whole stack: four node processes over DDS
(loopback, a private domain), lockstep, computed torque with the 10 %/5 % model error on the
2 s joint via-point case (401 states, about 20 s of CI time).

Lockstep must equal the offline sampled simulation (1e-9 rad; it is 0 bit for bit). The
tracking bound: the model error leaves a torque residual the servo has to hold against, at
most about 15.5 % of the gravity torque (1.10 x 1.05 - 1) plus the mass error on M qdd_d.
On joint 4, 23 N m of gravity over about 0.96 kg m^2 of inertia gives 3.7 rad/s^2, held by
Kp = 900 s^-2: 4.1 mrad. MAX_JOINT_ERROR is that estimate with 20 % margin (offline: 3.9 mrad).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from conftest import REPO
from robot_control.runner import RunOptions, run

CONFIG = REPO / 'config' / 'panda.yaml'
STEPS = 401
MAX_JOINT_ERROR = 5e-3   # rad, see the module docstring
MAX_TIP_ERROR = 2e-3     # m: 5 mrad over the Panda's ~0.4 m lever arms (offline 1.3 mm)


@pytest.fixture(scope='module')
def panda_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    return run(RunOptions(config=CONFIG, law='computed_torque', case='via_fast', mode='lockstep',
                          bag=Path(tmp_path_factory.mktemp('panda')) / 'lockstep', mass_error=0.10, com_error=0.05))


def test_panda_lockstep_equals_offline(panda_run):
    d = panda_run['offline_max_abs_diff']
    assert d['steps_compared'] == STEPS == d['steps_offline'] == d['steps_bag']
    assert d['q'] <= 1e-9 and d['tau'] <= 1e-9 * 87
    assert panda_run['messages']['all_recorded']
    assert panda_run['health']['verdict'] == 'ok', panda_run['health']


def test_panda_tracks_within_the_model_error_bound(panda_run):
    tr = panda_run['tracking']
    assert len(tr['max_joint_error_per_joint']) == 7
    assert 1e-4 < tr['max_joint_error'] < MAX_JOINT_ERROR  # not zero: the model error is in the loop
    assert tr['max_tip_error'] < MAX_TIP_ERROR
    plant = panda_run['node_stats']['sim_plant']
    assert plant['saturated_steps'] == 0 and panda_run['health']['controller_saturations'] == 0
    assert plant['position_limit_steps'] == 0 and plant['velocity_limit_steps'] == 0
    assert np.all(np.array(tr['peak_torque']) < [87, 87, 87, 87, 12, 12, 12])

"""The Panda (7 joints, from its URDF) through the whole stack: four node processes over DDS
(loopback, a private domain), lockstep, computed torque with the 10 %/5 % model error on the
2 s joint via-point case (401 states, about 20 s of CI time); then PD, PD + gravity and the
exact model on it, and the UR5 on its Cartesian line (about 20 s more).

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
from support.stack import REPO

from robot_control.launch.runner import RunOptions, format_summary, run

CONFIG = REPO / 'config' / 'panda.yaml'
STEPS = 401
MAX_JOINT_ERROR = 5e-3   # rad, see the module docstring
MAX_TIP_ERROR = 2e-3     # m: 5 mrad over the Panda's ~0.4 m lever arms (offline 1.3 mm)


@pytest.fixture(scope='module')
def panda_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    return run(RunOptions(config=CONFIG, law='computed_torque', case='via_fast', mode='lockstep',
                          bag=Path(tmp_path_factory.mktemp('panda')) / 'lockstep', mass_error=0.10,
                          com_error=0.05))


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


# the other laws and the UR5 (its Cartesian straight line, through the core's IK) over the same
# stack: lockstep equals offline under each, every message recorded, no saturation
SWEEP = [('panda', 'pd', 'via_fast', 0.0, 0.0), ('panda', 'pd_gravity', 'via_fast', 0.0, 0.0),
         ('panda', 'computed_torque', 'via_fast', 0.0, 0.0), ('ur5', 'computed_torque', 'line', 0.10, 0.05)]


@pytest.mark.parametrize('arm, law, case, mass, com', SWEEP, ids=['-'.join(s[:3]) for s in SWEEP])
def test_arm_lockstep_equals_offline_under_each_law(tmp_path: Path, arm: str, law: str, case: str,
                                                    mass: float, com: float) -> None:
    out = run(RunOptions(config=REPO / 'config' / f'{arm}.yaml', law=law, case=case, mode='lockstep',
                         bag=tmp_path / 'bag', mass_error=mass, com_error=com))
    d = out['offline_max_abs_diff']
    assert d['steps_compared'] == d['steps_offline'] == d['steps_bag'] > 400
    assert d['q'] <= 1e-9 and d['tau'] <= 1e-9 * 150, d
    assert out['messages']['all_recorded'] and out['health']['verdict'] == 'ok', out['health']
    plant, h = out['node_stats']['sim_plant'], out['health']
    assert plant['saturated_steps'] == 0 and plant['position_limit_steps'] == 0
    # PD lags and then overshoots: joint speeds above the URDF's limits, counted and shown in the summary
    assert (plant['velocity_limit_steps'] > 0) == law.startswith('pd'), plant['velocity_limit_steps']
    assert h['velocity_limit_steps'] == plant['velocity_limit_steps']
    if law.startswith('pd'):
        assert "beyond the URDF's limits: position 0 steps, velocity" in format_summary(out)
    tr = out['tracking']
    print(f"{arm} {law} {case}: max joint error {tr['max_joint_error']:.3g} rad, tip "
          f"{tr['max_tip_error']:.3g} m")
    if law == 'computed_torque' and mass == 0.0:
        assert tr['max_joint_error'] < 1e-4   # the exact model: only the sampling is left

"""The identification loop over DDS: an excitation run with encoder noise in the plant (lockstep,
equal to offline: the noise of state k is drawn alike in both), `robot-control identify` on its
bag, then computed torque with the identified model."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import yaml
from support.stack import CHILD_ENV, CONFIG, REPO

from robot_control.core.simulate import simulate
from robot_control.launch.runner import RunOptions, run
from robot_control.params.config import build_law, build_model, build_trajectory, load_model_file, load_params


def test_identify_from_a_noisy_excitation_run_then_track_near_the_exact_model(tmp_path: Path) -> None:
    doc = yaml.safe_load(Path(CONFIG).read_text())
    ros = doc['/**']['ros__parameters']
    ros['plant']['encoder_noise'] = {'position_stddev': 1e-4, 'velocity_stddev': 2e-3, 'seed': 1}
    ros['controller']['model_error'].update(mass=0.10, com=0.05)   # the prior: the lecture's error
    config = tmp_path / 'noisy.yaml'
    config.write_text(yaml.safe_dump(doc))
    summary = run(RunOptions(config=config, case='excitation', mode='lockstep', bag=tmp_path / 'exc'))
    d = summary['offline_max_abs_diff']
    assert d['q'] == 0.0 and d['tau'] == 0.0 and d['steps_compared'] == 2001, d
    assert 0 < summary['excitation_condition'] < 100
    out = tmp_path / 'model.yaml'
    cli = str(Path(sys.executable).with_name('robot-control'))
    res = subprocess.run([cli, 'identify', str(tmp_path / 'exc'), '--config', str(config), '--smooth', '21',
                          '--out', str(out)],
                         env=CHILD_ENV, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert 'torque residual RMS' in res.stdout and 'condition number' in res.stdout
    params = load_params(CONFIG)
    true = build_model(params)
    model = load_model_file(out, true)
    sim = simulate(true, build_law(params, model, 'computed_torque'), build_trajectory(params, true, 'fast'),
                   rate_hz=200.0)
    err = float(np.max(np.linalg.norm(sim.tip - sim.tip_d, axis=1)))
    print(f'identified from a noisy run: tip error {err:.3g} m (prior 3.2e-4, exact 5.9e-6)')
    assert err <= 3e-5

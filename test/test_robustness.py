"""The robustness study (robot_control.studies.robustness): batched runs against the one-run
simulator, the nominal study at zero uncertainty, computed torque's trend, the CLI.
Small batches (CI); `robot-control study robustness` runs the full one."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from robot_control.cli.main import main
from robot_control.studies.robustness import (
    BATCHED_LAWS,
    draw_errors,
    estimates,
    run_batched,
    run_robustness,
    run_serial,
    setup,
)
from robot_control.studies.study import run_study

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'lecture_2r.yaml'


@pytest.fixture(scope='module')
def s():
    return setup(CONFIG, 'fast')


@pytest.mark.parametrize('law', BATCHED_LAWS)
def test_batched_runs_equal_the_serial_simulation(s, law):
    """The same three perturbations (10 %), number for number: states, torques, tip error."""
    models = estimates(s.description, *draw_errors(0.10, 3, 2, seed=0))
    batch = run_batched(s, law, models)
    for i, m in enumerate(models):
        one = run_serial(s, law, m)
        assert one.saturations == batch.saturations[i] == 0   # an unsaturated (stable) run
        np.testing.assert_allclose(batch.q[i], one.q, rtol=0, atol=1e-11)
        np.testing.assert_allclose(batch.qd[i], one.qd, rtol=0, atol=1e-9)
        np.testing.assert_allclose(batch.tau[i], one.tau, rtol=1e-10, atol=1e-8)
        tip = np.max(np.linalg.norm(one.tip_d - one.tip, axis=1))
        assert batch.max_tip_error[i] == pytest.approx(tip, rel=1e-7, abs=1e-12)


def test_zero_uncertainty_and_the_lecture_error_give_the_nominal_study(s):
    """Level 0 is the study's exact-model result; +10 % mass / +5 % CG on every link is its
    uncertain cases."""
    study = run_study('lecture_2r', modes=('sampled',), config=CONFIG, workers=1,
                      cases=['pd_fast', 'feedforward_exact_fast', 'computed_torque_uncertain_fast',
                             'cartesian_uncertain_fast'])

    def nominal(case):
        return study['cases'][case]['results']['sampled']['max_tip_error']
    result = run_robustness(CONFIG, levels=[0.0], runs=2, laws=['pd', 'feedforward'])
    for law, case in (('pd', 'pd_fast'), ('feedforward', 'feedforward_exact_fast')):
        assert result['laws'][law]['0']['max_tip_error'] == pytest.approx([nominal(case)] * 2, rel=1e-9)
    lecture = s.description.perturbed(0.10, 0.05, 1.0)
    for law, case in (('computed_torque', 'computed_torque_uncertain_fast'),
                      ('cartesian_computed_torque', 'cartesian_uncertain_fast')):
        assert run_batched(s, law, [lecture]).max_tip_error[0] == pytest.approx(nominal(case), rel=1e-7)


def test_computed_torque_error_grows_with_uncertainty_on_average():
    levels = [0.0, 0.1, 0.2, 0.3]
    result = run_robustness(CONFIG, levels=levels, runs=6, seed=1, laws=['computed_torque'])
    mean = [result['laws']['computed_torque'][f'{u:g}']['mean'] for u in levels]
    assert all(b > a for a, b in zip(mean, mean[1:], strict=False)), mean
    assert mean[-1] > 10 * mean[0]


def test_draws_are_seeded_and_scale_with_the_level():
    m1, c1 = draw_errors(0.1, 4, 2, seed=5)
    m3, c3 = draw_errors(0.3, 6, 2, seed=5)
    np.testing.assert_allclose(3 * m1, m3[:4])      # the same directions, more runs extend them
    np.testing.assert_allclose(3 * c1, c3[:4])
    assert np.all(np.abs(m3) <= 0.3) and not np.allclose(draw_errors(0.3, 6, 2, seed=6)[0], m3)
    with pytest.raises(ValueError, match='fractions'):
        draw_errors(1.2, 2, 2, seed=0)


def test_cli_writes_the_json_and_the_plot(tmp_path, capsys):
    out = tmp_path / 'rob'
    rc = main(['study', 'robustness', '--config', str(CONFIG), '--runs', '2', '--levels', '0', '0.2',
               '--laws', 'pd', 'computed_torque', '--out', str(out)])
    text = capsys.readouterr().out
    assert rc == 0 and 'median / worst' in text and 'computed_torque' in text
    data = json.loads((out / 'robustness.json').read_text())
    assert (data['levels'] == [0.0, 0.2] and data['runs'] == 8
            and set(data['laws']) == {'pd', 'computed_torque'})
    entry = data['laws']['computed_torque']['0.2']
    assert len(entry['max_tip_error']) == 2 and entry['median'] <= entry['worst']
    assert (out / 'robustness.png').stat().st_size > 10_000
    assert main(['study', 'robustness', '--laws', 'nope', '--no-plots']) == 2

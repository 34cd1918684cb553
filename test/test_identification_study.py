"""The identification study (robot_control.studies.identification_study) on the lecture 2R:
the identified model tracks as the exact one does, the adaptive law learns pass by pass, and
the CLI writes the numbers and the figures. The full study (three arms) is in docs/identification.md."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from robot_control.cli.main import main
from robot_control.studies.identification_study import (
    format_identification_study,
    identify_offline,
    run_identification_study,
)
from robot_control.studies.robustness import run_robustness

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'lecture_2r.yaml'


def test_the_study_on_the_2r_meets_the_targets_and_writes_its_figures(tmp_path) -> None:
    # the noisy row's target is checked over DDS (test/stack/test_identify_stack.py)
    out = tmp_path / 'ident'
    data = run_identification_study(robots=['lecture_2r'], out=out, noise=False)
    text = format_identification_study(data)
    assert 'lecture_2r ' in text and 'per pass' in text
    assert json.loads((out / 'identification.json').read_text())['robots'].keys() == {'lecture_2r'}
    tip = data['robots']['lecture_2r']['max_tip_error']
    assert tip['identified'] <= 1.5e-5 and tip['prior'] >= 3e-4 and tip['exact'] < tip['prior'] / 10
    passes = data['adaptive']
    assert passes['adaptive_computed_torque']['per_pass'][-1] <= 3e-5
    assert min(passes['computed_torque']['per_pass']) >= 3e-4
    assert passes['adaptive_computed_torque']['saturations'] == 0
    assert passes['estimates']['consistent_every_step']
    for name in ('identification_tracking.png', 'identification_adaptive.png'):
        assert (out / name).stat().st_size > 10_000


def test_the_cli_refuses_an_unknown_arm() -> None:
    with pytest.raises(SystemExit) as exc:
        main(['study', 'identification', '--robots', 'nope'])
    assert exc.value.code == 2


def test_the_five_axis_arm_is_identified_from_its_excitation_case() -> None:
    row = identify_offline('five_axis', 'experiment')
    assert row['excitation_saturations'] == 0 and row['base_parameters'] == 39
    assert row['held_out_residual_percent']['identified'] < 0.1 * row['held_out_residual_percent']['prior']
    tip = row['max_tip_error']
    assert tip['identified'] <= 1.5 * tip['exact'] and tip['prior'] > 5 * tip['exact']


def test_the_robustness_study_runs_the_adaptive_law_one_run_at_a_time() -> None:
    result = run_robustness(CONFIG, levels=[0.1], runs=2,
                            laws=['adaptive_computed_torque', 'computed_torque'])
    ad, ct = result['laws']['adaptive_computed_torque']['0.1'], result['laws']['computed_torque']['0.1']
    assert len(ad['max_tip_error']) == 2 and ad['saturated_runs'] == 0
    assert ad['median'] < ct['median']   # it learns within the one pass
    assert 'the adaptive law one run at a time' in result['batching']

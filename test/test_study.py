"""The offline lecture study (robot_control.studies.study), sampled mode, in loose bands.

Link 2 is ASSUMED (config/lecture_2r.yaml). PD slow (120 s) is left out to keep this under
10 s; `robot-control study lecture_2r` runs every case in both modes.
"""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from robot_control.studies import study
from robot_control.studies.study import CASES, REPORTED, format_table, lecture_reported, run_study

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'lecture_2r.yaml'
FAST = [c for c in CASES if CASES[c]['case'] == 'fast']


@pytest.fixture(scope='module')
def sampled(tmp_path_factory):
    out = tmp_path_factory.mktemp('study')
    return run_study('lecture_2r', modes=('sampled',), out=out, config=CONFIG, cases=FAST), out


def results(result, case, mode='sampled'):
    return result['cases'][case]['results'][mode]


def test_bands(sampled):
    result, _ = sampled
    pd = results(result, 'pd_fast')
    assert 0.02 < pd['max_joint_error'] < 0.035
    assert 180.0 < pd['peak_torque'][0] < 260.0
    assert results(result, 'feedforward_exact_fast')['max_tip_error'] < 1e-4
    for case in ('computed_torque_uncertain_fast', 'cartesian_uncertain_fast'):
        r = results(result, case)
        assert 1e-5 < r['max_tip_error'] < 1e-3
        assert r['max_tip_error'] < pd['max_tip_error'] / 10
    for case in FAST:
        r = results(result, case)
        assert r['max_tip_error'] >= max(r['max_tip_error_x'], r['max_tip_error_y'])
        assert len(r['peak_torque']) == 2 and r['steps'] == 401


def test_result_carries_reported_values_and_assumption(sampled):
    result, _ = sampled
    assert result['modes'] == ['sampled']
    assert 'ASSUMED' in result['assumption']
    assert result['cases']['pd_fast']['reported']['max_joint_error'] == pytest.approx(0.03)
    assert result['cases']['feedforward_exact_fast']['reported']['max_tip_error'] == pytest.approx(1e-10)
    assert result['cases']['computed_torque_uncertain_fast']['model_error'] == {'mass': 0.10, 'com': 0.05}
    assert result['cases']['pd_fast']['model_error'] == {'mass': 0.0, 'com': 0.0}
    assert json.loads(json.dumps(result))['cases'].keys() == result['cases'].keys()   # `study --json`


def test_table(sampled):
    result, _ = sampled
    text = format_table(result)
    assert 'ASSUMED' in text and 'l2=1, r2=0.4, m2=8, Izz=8/12' in text
    assert '200 Hz zero-order hold' in text and 'inside the integrator' in text
    assert 'lecture reported' in text and 'ours sampled' in text and 'ours continuous' not in text
    for case in FAST:
        assert case in text
    assert '0.023' in text and '225' in text   # the lecture's PD fast values


def test_pngs_written(sampled):
    result, out = sampled
    paths = [Path(p) for p in result['plots']]
    assert paths and all(p.is_file() and p.stat().st_size > 1000 and p.parent == out for p in paths)
    names = {p.name for p in paths}
    for case in FAST:
        for what in ('joint_errors', 'tip_errors', 'torques', 'joint_angles'):
            assert f'{case}_sampled_{what}.png' in names
    assert 'compare_pd_vs_computed_torque_fast.png' in names


def test_no_plots_without_out():
    result = run_study('lecture_2r', modes=['sampled'], out=None, config=CONFIG, cases=['pd_fast'], workers=1)
    assert result['plots'] == []
    assert 0.02 < results(result, 'pd_fast')['max_joint_error'] < 0.035


def test_table_side_by_side_both_modes():
    fake = {'study': 'lecture_2r', 'config': 'c.yaml', 'modes': ['sampled', 'continuous'],
            'assumption': study.ASSUMPTION, 'reported_source': 'x', 'uncertainty': {'mass': 0.1, 'com': 0.05},
            'cases': {'feedforward_exact_fast': {
                'reported': {'max_tip_error': 1e-10},
                'results': {m: {'max_joint_error': v, 'max_tip_error': v, 'max_tip_error_x': v,
                                'max_tip_error_y': v, 'peak_torque': [176.9, 79.8], 'saturations': 0}
                            for m, v in (('sampled', 5.851e-06), ('continuous', 7.6e-15))}}}}
    text = format_table(fake)
    assert 'ours sampled' in text and 'ours continuous' in text
    row = next(line for line in text.splitlines() if 'max tip error' in line)
    assert row.split()[-3:] == ['1e-10', '5.851e-06', '7.600e-15']


def test_reported_values_are_the_documented_constants():
    values, source = lecture_reported()
    assert values == REPORTED and 'docs/studies.md' in source


def test_bad_arguments():
    with pytest.raises(ValueError, match='unknown study'):
        run_study('five_axis')
    with pytest.raises(ValueError, match='modes'):
        run_study('lecture_2r', modes=('zoh',), config=CONFIG)
    with pytest.raises(ValueError, match='case'):
        run_study('lecture_2r', modes=('sampled',), config=CONFIG, cases=['nope'])


def test_a_case_plot_legend_names_the_case_as_its_title_does() -> None:
    """Legends say 'PD, fast (2 s) (sampled)', as the title ('PD, fast (2 s)'), not 'pd_fast'."""
    config = str(Path(__file__).resolve().parents[1] / 'config' / 'lecture_2r.yaml')
    name, mode, _, run, _ = study._run_case(('pd_fast', 'sampled', config, None, None))
    assert run.label == f"{CASES['pd_fast']['description']} (sampled)" == 'PD, fast (2 s) (sampled)'


def test_the_default_pool_takes_only_the_idle_cpus(monkeypatch) -> None:
    from robot_control.studies import study
    monkeypatch.setattr(study.os, 'cpu_count', lambda: 2)
    for load, want in ((0.1, 2), (1.2, 1), (5.9, 1)):
        monkeypatch.setattr(study.os, 'getloadavg', lambda load=load: (load, load, load))
        assert study._workers(6, None) == want, load
    assert study._workers(6, 3) == 3 and study._workers(1, None) == 1


def test_study_bags_are_stack_bags_of_the_offline_runs(tmp_path):
    """--bags: each sampled run as a bag in the stack's layout. load_run (what report reads)
    gives the study's own numbers back, and /tf's tip is the model's forward kinematics."""
    import numpy as np
    from rosbags.highlevel import AnyReader
    from support.frames import tip_from_transforms

    from robot_control.params.config import build_model, load_params
    from robot_control.results.analysis import load_run, tracking_summary
    cases = ['pd_fast', 'computed_torque_uncertain_fast']
    out = run_study('lecture_2r', modes=('sampled', 'continuous'), config=CONFIG, cases=cases,
                    bags=tmp_path / 'bags', workers=1)
    model = build_model(load_params(CONFIG))
    assert sorted(p.name for p in (tmp_path / 'bags').iterdir()) == sorted(f'{c}_sampled' for c in cases)
    for case in cases:
        metrics = out['cases'][case]['results']['sampled']
        bag = Path(metrics['bag'])
        back = tracking_summary(load_run(bag, model))
        assert back['max_tip_error'] == pytest.approx(metrics['max_tip_error'], rel=1e-12)
        assert back['max_joint_error'] == pytest.approx(metrics['max_joint_error'], rel=1e-12)
        with AnyReader([bag]) as reader:
            conns = {c.topic: c for c in reader.connections}
            assert {'/joint_states', '/effort_controller/commands', '/desired_trajectory', '/tf',
                    '/computed_torque_controller/tracking_error', '/robot_description'} == set(conns)
            states = [reader.deserialize(raw, c.msgtype) for c, _, raw in
                      reader.messages(connections=[conns['/joint_states']])]
            tfs = [reader.deserialize(raw, c.msgtype) for c, _, raw in
                   reader.messages(connections=[conns['/tf']])]
        assert len(states) == len(tfs) == 401
        worst = 0.0
        for state, tf in zip(states, tfs, strict=True):
            root, tip = tip_from_transforms(tf)
            assert root == 'base_link'
            worst = max(worst, float(np.max(np.abs(tip - model.tip_position(np.array(state.position))))))
        assert worst <= 1e-9
    with pytest.raises(ValueError, match='exists'):
        run_study('lecture_2r', modes=('sampled',), config=CONFIG, cases=['pd_fast'], bags=tmp_path / 'bags')

"""Params files: the lecture file, error messages that name the parameter, the five-axis arm."""
from __future__ import annotations

import copy
import re
from pathlib import Path

import numpy as np
import pytest

from robot_control.core.laws import ReferenceShapedServo
from robot_control.core.simulate import simulate
from robot_control.core.validation import ConfigError
from robot_control.params.config import (
    build_gains,
    build_law,
    build_model,
    build_trajectory,
    case_duration,
    estimate_model,
    flatten,
    load_params,
    unflatten,
)

CONFIG = Path(__file__).resolve().parents[1] / 'config'
LECTURE_YAML = CONFIG / 'lecture_2r.yaml'
FIVE_AXIS_YAML = CONFIG / 'five_axis.yaml'


@pytest.fixture(scope='module')
def lecture() -> dict:
    return load_params(LECTURE_YAML)


@pytest.fixture
def params(lecture) -> dict:
    return copy.deepcopy(lecture)


def test_load_lecture_params(lecture):
    assert set(lecture) >= {'robot', 'trajectory', 'controller', 'plant'}
    assert lecture['robot']['joints'] == ['joint1', 'joint2']
    assert lecture['robot']['joint1']['mass'] == 12.456 and lecture['robot']['payload']['mass'] == 2.5
    assert lecture['controller']['natural_frequency'] == [85.0, 75.0]
    stated = {k: v for k, v in lecture['trajectory']['cases'].items() if k not in ('excitation', 'fast_x10')}
    assert stated == {'fast': 2.0, 'slow': 120.0}
    assert lecture['trajectory']['cases']['excitation']['kind'] == 'excitation'
    assert lecture['plant']['rate_hz'] == 200.0
    assert case_duration(lecture, 'slow') == 120.0 and case_duration(lecture, None) == 2.0
    flat = flatten(lecture)
    assert flat['controller.model_error.mass'] == 0.0 and unflatten(flat) == lecture
    gains = build_gains(lecture, 2)
    np.testing.assert_allclose(gains.kp, [7225.0, 5625.0])
    np.testing.assert_allclose(gains.kv, [340.0, 300.0])
    assert build_law(lecture, build_model(lecture)).name == 'computed_torque'


def test_node_specific_block_overrides_the_wildcard(tmp_path):
    f = tmp_path / 'p.yaml'
    f.write_text('/**:\n  ros__parameters:\n    controller: {law: pd, kp: [1.0]}\n'
                 'ctl:\n  ros__parameters:\n    controller: {law: feedforward}\n')
    assert load_params(f)['controller'] == {'law': 'pd', 'kp': [1.0]}
    assert load_params(f, 'ctl')['controller'] == {'law': 'feedforward', 'kp': [1.0]}


@pytest.mark.parametrize('text,line', [
    ('/**:\n  ros__parameters:\n    controller:\n      law: pd: x\n', 4),
    ('/**:\n  ros__parameters:\n    plant:\n      rate_hz: 200\n    controller:\n\tlaw: pd\n', 6),
])
def test_bad_yaml_names_file_and_line(tmp_path, text, line):
    f = tmp_path / 'broken_params.yaml'
    f.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_params(f)
    assert str(f) in str(err.value) and f'line {line}' in str(err.value)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match='nowhere.yaml'):
        load_params(tmp_path / 'nowhere.yaml')


def test_unknown_law(params):
    model = build_model(params)
    with pytest.raises(ConfigError, match=re.escape('controller.law')):
        build_law(params, model, 'bang_bang')
    params['controller']['law'] = 'bang_bang'
    with pytest.raises(ConfigError, match=re.escape('controller.law')):
        build_law(params, model)


@pytest.mark.parametrize('section,name', [
    ({'kp': [-100.0, 100.0], 'kv': [10.0, 10.0]}, 'controller.kp'),
    ({'kp': [100.0, 100.0], 'kv': [10.0, -10.0]}, 'controller.kv'),
    ({'natural_frequency': [-85.0, 75.0], 'damping_ratio': [2.0, 2.0]}, 'controller.natural_frequency'),
    ({'natural_frequency': [85.0, 75.0], 'damping_ratio': [2.0, -2.0]}, 'damping_ratio'),
    ({'natural_frequency': [85.0], 'damping_ratio': [2.0, 2.0]}, 'controller.natural_frequency'),
    ({'natural_frequency': [85.0, 75.0, 60.0], 'damping_ratio': [2.0, 2.0]}, 'controller.natural_frequency'),
    ({'natural_frequency': [85.0, 75.0], 'damping_ratio': [2.0]}, 'controller.damping_ratio'),
    ({'natural_frequency': [85.0, 'fast'], 'damping_ratio': [2.0, 2.0]}, 'controller.natural_frequency'),
])
def test_bad_gains_name_the_parameter(params, section, name):
    params['controller'] = {'law': 'pd', **section}
    with pytest.raises(ConfigError, match=re.escape(name)):
        build_law(params, build_model(params))


def test_unknown_case(params):
    with pytest.raises(ConfigError, match=re.escape('trajectory.cases')):
        build_trajectory(params, build_model(params), 'medium')


@pytest.mark.parametrize('key,value,name', [
    ('kind', 'spline', 'trajectory.kind'),
    ('kind', 3, 'trajectory.kind'),
    ('time_scaling', 'septic', 'trajectory.time_scaling'),
    ('ik', 'jacobian_transpose', 'trajectory.ik'),
    ('points', [0.0, 0.55, 0.0], 'trajectory.points'),
    ('duration', -2.0, 'trajectory.duration'),
    ('task_axes', [0, 5], 'trajectory.task_axes'),
    ('elbow', 0, 'trajectory.elbow'),
])
def test_bad_trajectory_names_the_parameter(params, key, value, name):
    params['trajectory'][key] = value
    with pytest.raises(ConfigError, match=re.escape(name)):
        build_trajectory(params, build_model(params))


def test_missing_parameter_is_named(params):
    del params['trajectory']['kind']
    with pytest.raises(ConfigError, match=re.escape('trajectory.kind')):
        build_trajectory(params, build_model(params))
    with pytest.raises(ConfigError, match=re.escape('robot')):
        build_model({'controller': {}})


def test_model_error_builds_the_perturbed_estimate(params):
    true = build_model(params)
    assert estimate_model(params, true) is true                 # 0 % in the lecture file
    est = estimate_model(params, true, mass=0.10, com=0.05)
    q = np.zeros(2)
    assert est.gravity(q)[0] > true.gravity(q)[0] + 20.0
    params['controller']['model_error'] = {'mass': 0.1, 'com': 0.05, 'sign': 3.0}
    with pytest.raises(ConfigError, match=re.escape('controller.model_error')):
        estimate_model(params, true)


def test_unknown_units_are_rejected():
    five = load_params(FIVE_AXIS_YAML)
    five['trajectory']['units'] = 'degrees'
    with pytest.raises(ConfigError, match=re.escape('trajectory.units')):
        build_trajectory(five, build_model(five), 'experiment')


# -- the five-axis servo experiment (representative model) ----------------------------------
@pytest.fixture(scope='module')
def five():
    params = load_params(FIVE_AXIS_YAML)
    true = build_model(params)
    return params, true, estimate_model(params, true), build_trajectory(params, true, 'experiment')


def test_five_axis_file_builds(five):
    params, true, est, traj = five
    assert true.dof == 5 and true.has_tip and true.has_friction
    axes = [j.axis for j in true.description.joints]
    assert abs(axes[0][2]) == 1.0                                # joint 1 vertical
    assert axes[1][2] == 0.0 and axes[2][2] == 0.0               # shoulder, elbow horizontal
    assert est is not true                                       # the CAD-model estimate is perturbed
    assert traj.duration == 4.0 and params['plant']['rate_hz'] == 200.0
    start, via = np.radians([0, 0, -90, 180, 0]), np.radians([30, 40, -60, 180, 0])
    np.testing.assert_allclose(traj.sample(0.0).q, start, atol=1e-15)
    np.testing.assert_allclose(traj.sample(2.0).q, via, atol=1e-15)
    np.testing.assert_allclose(traj.sample(4.0).q, start, atol=1e-15)
    assert np.all(traj.sample(1.0).q[1:3] > start[1:3])          # out: shoulder and elbow lift ...
    assert np.all(true.gravity(traj.sample(1.0).q)[1:3] > 1.0)   # ... against gravity
    law = build_law(params, est)
    assert isinstance(law, ReferenceShapedServo) and not law.model_based


def test_five_axis_model_based_reference_reduces_joint_errors(five):
    params, true, est, traj = five
    rate, sub = float(params['plant']['rate_hz']), int(params['plant']['substeps'])
    err = {}
    for law in ('reference_shaping', 'reference_shaping_model'):
        r = simulate(true, build_law(params, est, law), traj, rate_hz=rate, mode='sampled', substeps=sub)
        assert r.saturations == 0
        err[law] = np.degrees(np.max(np.abs(r.q - r.q_d), axis=0))
    plain, model = err['reference_shaping'], err['reference_shaping_model']
    assert np.all(model[:3] < plain[:3])                         # joints 1-3, as in the lecture
    assert 1.0 < plain[0] < 10.0                                 # a few degrees without the model (~2.8)
    assert model[0] < 0.5 * plain[0]                             # lecture: ~5 deg -> ~2 deg


def test_params_file_as_given_or_a_bare_name_from_the_package(tmp_path, monkeypatch) -> None:
    from robot_control.core.validation import ConfigError
    from robot_control.params.config import resolve_params_file
    monkeypatch.chdir(tmp_path)
    here = tmp_path / 'mine.yaml'
    here.write_text('/**:\n  ros__parameters: {}\n')
    assert resolve_params_file('mine.yaml') == Path('mine.yaml')   # the caller's folder first
    assert resolve_params_file('lecture_2r.yaml').name == 'lecture_2r.yaml'   # then the package's config/
    assert resolve_params_file('lecture_2r.yaml').parent.name == 'config'
    with pytest.raises(ConfigError, match="does not exist here nor in the package's config/"):
        resolve_params_file('nope.yaml')
    with pytest.raises(ConfigError, match='config/nope.yaml.* does not exist$'):
        resolve_params_file('config/nope.yaml')
    with pytest.raises(ConfigError, match='is a directory, not a params file'):
        resolve_params_file(tmp_path)

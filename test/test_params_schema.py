"""The parameter schema (robot_control/params/schema.py), offline: ranges, unknown keys, -p overrides.

The same checks run in the nodes (test/stack/test_params_hardening.py) and in the runner."""
from __future__ import annotations

import copy
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml

from robot_control.core.validation import ConfigError
from robot_control.launch.runner import RunOptions, stack_overrides
from robot_control.params import schema
from robot_control.ros.node_params import check_overrides, ros_overrides

CONFIG = Path(__file__).resolve().parents[1] / 'config'
LECTURE = yaml.safe_load((CONFIG / 'lecture_2r.yaml').read_text())


def _edited(edit: Callable[[dict[str, Any]], None]) -> dict[str, Any]:
    data = copy.deepcopy(LECTURE)
    edit(data['/**']['ros__parameters'])
    return data


def _error(data: Any) -> str:
    with pytest.raises(ConfigError) as err:
        schema.check_params_file(data, 'p.yaml')
    text = str(err.value)
    assert '\n' not in text
    return text


@pytest.mark.parametrize('name', ['lecture_2r.yaml', 'five_axis.yaml'])
def test_shipped_params_files_pass(name: str) -> None:
    schema.check_params_file(CONFIG / name)


@pytest.mark.parametrize('mode,ns', [('lockstep', None), ('realtime', 'arm1')])
def test_the_runners_overrides_pass(tmp_path: Path, mode: str, ns: str | None) -> None:
    opts = RunOptions(config=CONFIG / 'lecture_2r.yaml', law='feedforward', case='fast', mode=mode,
                      mass_error=0.1,
                      com_error=0.05, error_sign=-1.0, rate_hz=500.0, namespace=ns, realtime_priority=50)
    schema.check_params_file(stack_overrides(opts, 2.0, tmp_path, tmp_path / 'bag'))


# item 10: every numeric parameter has a range (finite, and within sane bounds)
@pytest.mark.parametrize('key,value,needle', [
    ('plant.rate_hz', 2e9, 'plant.rate_hz: expected a double in [1, 10000], got 2000000000.0'),
    ('plant.rate_hz', float('inf'), 'plant.rate_hz: expected a double in [1, 10000], got inf'),
    ('plant.substeps', 1_000_000_000, 'plant.substeps: expected an integer in [1, 1000]'),
    ('plant.substeps', 10.5, 'plant.substeps: expected an integer'),
    ('plant.command_timeout', float('inf'), 'plant.command_timeout: expected a double in (0, 3600]'),
    ('plant.command_timeout', 0.0, 'plant.command_timeout: expected a double in (0, 3600]'),
    ('controller.natural_frequency', [85.0, float('nan')],
     'controller.natural_frequency: expected a list of doubles'),
    ('controller.damping_ratio', [-2.0, 2.0],
     'controller.damping_ratio: expected a list of doubles each in (0, 100]'),
    ('trajectory.cases.fast', -2.0, 'trajectory.cases.fast: expected a double in (0, 10000000]'),
    ('trajectory.points', [0.0, float('inf')],
     'trajectory.points: expected a list of doubles each in [-10000, 10000], got [0.0, inf]'),
    ('trajectory.points', [0.0, 1e12],
     'trajectory.points: expected a list of doubles each in [-10000, 10000]'),
    ('trajectory.ik_seed', [0.0, 1e6],
     'trajectory.ik_seed: expected a list of doubles each in [-1000, 1000]'),
    ('trajectory.segment_durations', [1.0, 1e9],
     'trajectory.segment_durations: expected a list of doubles each in'),
])
def test_out_of_range_values_are_refused_naming_the_range(key: str, value: Any, needle: str) -> None:
    *parents, leaf = key.split('.')

    def edit(p: dict[str, Any]) -> None:
        for part in parents:
            p = p[part]
        p[leaf] = value
    assert needle in _error(_edited(edit))


# item 11: a key that no node of the stack declares (for the node it is given to) is an error, with a hint
def test_unknown_keys_are_refused_with_a_did_you_mean_hint() -> None:
    typo = _edited(lambda p: p['plant'].update(safe_acton='zero_effort'))
    assert _error(typo) == ('p.yaml [/**]: plant.safe_acton: unknown parameter (no node of the stack '
                            'declares it); did you mean plant.safe_action?')
    joint = _edited(lambda p: p['robot']['joint1'].update(frcition_viscous=1.0))
    assert ('robot.joint1.frcition_viscous: unknown key; did you mean robot.joint1.friction_viscous?'
            in _error(joint))
    # a node's own section is checked against that node's parameters only
    misplaced = {'/**/bag_recorder': {'ros__parameters': {'plant': {'safe_action': 'brake'}}}}
    assert 'no node of bag_recorder declares it' in _error(misplaced)
    # nested mappings read by the builders: free keys (cases, joints), and other nodes' sections are not ours
    ok = _edited(lambda p: p['trajectory']['cases'].update(very_slow=600.0))
    ok['/**/bag_replay'] = {'ros__parameters': {'rate': 2.0}}
    schema.check_params_file(ok)


# item 12: a -p override of the wrong type, which rcl drops silently over a params file's value, is refused
def test_wrong_type_overrides_are_refused() -> None:
    argv = ['x', '--ros-args', '--params-file', 'f.yaml', '-p', 'plant.rate_hz:=fast', '-p',
            'other:case:=slow',
            '--param', 'plant.substeps:=20', '--', '-p', 'not_ros:=1']
    assert ros_overrides(argv, 'sim_plant') == {'plant.rate_hz': 'fast', 'plant.substeps': '20'}
    with pytest.raises(ConfigError) as err:   # rcl kept the file's 200.0
        check_overrides({'plant.rate_hz': 200.0}, {'plant.rate_hz': 'fast'})
    assert str(err.value) == ("plant.rate_hz: expected a double in [1, 10000], got 'fast' "
                              "(-p plant.rate_hz:=fast; rcl kept 200.0)")
    with pytest.raises(ConfigError, match=r'plant.substeps: expected an integer in \[1, 1000\]'):
        check_overrides({'plant.substeps': 10}, {'plant.substeps': '5.5'})
    with pytest.raises(ConfigError, match='did you mean plant.safe_action'):
        check_overrides({}, {'plant.safe_acton': 'brake'})
    # applied overrides pass: an integer for a double, 1e3 (a double to rcl), a list
    check_overrides({'plant.rate_hz': 500, 'plant.damping': 1000.0,
                     'controller.natural_frequency': [1.0, 2.0]},
                    {'plant.rate_hz': '500', 'plant.damping': '1e3',
                     'controller.natural_frequency': '[1.0, 2.0]'})


def test_the_schema_is_the_shipped_file_and_every_parameter_says_read_only() -> None:
    text = schema.SCHEMA_FILE.read_text()
    assert schema.SCHEMA_FILE.name == 'parameters.yaml' and '_SCHEMA_YAML' not in text
    assert all(isinstance(s.read_only, bool) for s in schema.SCHEMA.values())
    live = {n for n, s in schema.SCHEMA.items() if not s.read_only}
    assert {'plant.safe_action', 'plant.damping', 'plant.command_timeout', 'plant.max_late_periods',
            'controller.law', 'controller.model_error.mass'} <= live
    assert all(n.startswith(('plant.', 'controller.', 'handover.')) for n in live), live


def test_the_recorders_default_topics_are_the_stack_topics_but_the_named_few() -> None:
    from robot_control.nodes import bag_recorder as rec
    assert rec.DEFAULT_TOPICS == [t for t in rec.STACK_TOPICS if t not in rec.NOT_BY_DEFAULT]


def test_a_params_file_holds_a_bounded_number_of_parameters_foreign_sections_too() -> None:
    from robot_control.params.schema import MAX_PARAMETERS, check_params_file
    own = {'/**': {'ros__parameters': {'controller': {'law': 'pd'}}}}
    check_params_file(dict(own, other_node={'ros__parameters': {f'k{i}': i for i in range(100)}}), 'f.yaml')
    flood = dict(own, other_node={'ros__parameters': {f'k{i}': i for i in range(MAX_PARAMETERS)}})
    with pytest.raises(ConfigError, match=rf'f.yaml: {MAX_PARAMETERS + 1} parameters, more than the '):
        check_params_file(flood, 'f.yaml')


def test_a_default_comes_from_the_schema_and_a_wrong_type_is_named() -> None:
    """Code reads a parameter's default from the schema, never a number of its own."""
    assert schema.default('plant.rate_hz') == schema.SCHEMA['plant.rate_hz'].default == 200.0
    assert schema.default('controller.model_error.seed') is None   # no default: absent means unset
    assert schema.value({}, 'plant.substeps', int) == schema.SCHEMA['plant.substeps'].default
    assert schema.value({'plant': {'rate_hz': 500.0}}, 'plant.rate_hz', (int, float)) == 500.0
    with pytest.raises(ConfigError, match=r'^plant.rate_hz: expected'):
        schema.value({'plant': {'rate_hz': 'fast'}}, 'plant.rate_hz', (int, float))

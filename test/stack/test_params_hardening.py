"""Bad parameters end a real node, or `robot-control run` before it starts anything, with exit
code 2 and one line naming the parameter and what it allows (issue 9, items 10-13)."""
from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml
from support.stack import (
    CHILD_ENV,
    CONFIG,
    PLANT,
    RECORDER,
    REPO,
    START_TIMEOUT,
    Launcher,
    TestNode,
    write_yaml,
)


def _config_with(d: Path, name: str, **plant: Any) -> Path:
    data = yaml.safe_load(CONFIG.read_text())
    data['/**']['ros__parameters']['plant'].update(plant)
    return write_yaml(d / f'{name}.yaml', data)


def _cases(d: Path) -> dict[str, tuple[str, list[Path], list[str], list[str]]]:
    """case -> (module, params files, ros args, what the one line says)."""
    (d / 'a_file').write_text('')
    return {
        'rate_2e9': (PLANT, [CONFIG], ['-p', 'plant.rate_hz:=2e9'],
                     ['plant.rate_hz', 'a double in [1, 10000]']),
        'rate_inf': (PLANT, [_config_with(d, 'inf', rate_hz=float('inf'))], [],
                     ['plant.rate_hz', 'a double in [1, 10000], got inf']),
        'substeps_1e9': (PLANT, [CONFIG], ['-p', 'plant.substeps:=1000000000'],
                         ['plant.substeps', 'an integer in [1, 1000]']),
        'misspelt_key': (PLANT, [_config_with(d, 'typo', safe_acton='zero_effort')], [],
                         ['plant.safe_acton: unknown parameter', 'did you mean plant.safe_action?']),
        'rate_fast': (PLANT, [CONFIG], ['-p', 'plant.rate_hz:=fast'],
                      ["plant.rate_hz: expected a double in [1, 10000], got 'fast'"]),
        'bag_path_unwritable': (RECORDER, [CONFIG], ['-p', f'bag_path:={d / "a_file" / "bag"}'],
                                ['bag_path: cannot create', 'Not a directory']),
    }


@pytest.fixture(scope='module')
def runs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, tuple[int, str, list[str]]]]:
    """Every case's node, three at a time (they only start and exit): case -> (code, output, needles)."""
    d = tmp_path_factory.mktemp('bad_params')
    cases = list(_cases(d).items())
    launcher = Launcher(d / 'logs')
    out: dict[str, tuple[int, str, list[str]]] = {}
    try:
        for i in range(0, len(cases), 3):
            procs = {c: launcher.start(c, module, *args, params=files)
                     for c, (module, files, args, _) in cases[i:i + 3]}
            out.update({c: (p.wait(START_TIMEOUT + 30), p.output(),
                            dict(cases)[c][3]) for c, p in procs.items()})
        yield out
    finally:
        launcher.close()


def _one_line(code: int, out: str, needles: list[str]) -> None:
    assert code == 2, out
    assert 'Traceback' not in out, out
    lines = [ln for ln in out.splitlines() if ln.strip()]
    assert len(lines) == 1 and 'invalid parameter' in lines[0], out
    for n in needles:
        assert n in lines[0], lines[0]


@pytest.mark.parametrize('case', ['rate_2e9', 'rate_inf', 'substeps_1e9'])
def test_item10_out_of_range_numbers_end_the_plant_in_one_line(runs, case: str) -> None:
    _one_line(*runs[case])


def test_item11_a_misspelt_key_ends_the_plant_with_a_hint(runs) -> None:
    _one_line(*runs['misspelt_key'])


def test_item12_a_wrong_type_override_is_refused_not_dropped(runs) -> None:
    _one_line(*runs['rate_fast'])


def test_item13_an_unwritable_bag_path_is_one_line(runs) -> None:
    _one_line(*runs['bag_path_unwritable'])


def _run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, '-m', 'robot_control.cli.main', 'run', *args], cwd=REPO,
                          env=CHILD_ENV,
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize('what', ['misspelt_key', 'rate_2e9', 'bag_under_a_file', 'huge_key'])
def test_item13_the_runner_refuses_bad_parameters_before_it_starts_a_process(tmp_path: Path,
                                                                             what: str) -> None:
    (tmp_path / 'a_file').write_text('')
    config, bag = CONFIG, tmp_path / 'bag'
    if what == 'misspelt_key':
        config = _config_with(tmp_path, 'typo', safe_acton='zero_effort')
    elif what == 'rate_2e9':
        config = _config_with(tmp_path, 'rate', rate_hz=2e9)
    elif what == 'huge_key':   # the error quotes the key: capped (2000 characters) with a note
        config = _config_with(tmp_path, 'huge', **{'k' * 200_000: 1})
    else:
        bag = tmp_path / 'a_file' / 'bag'
    r = _run_cli(str(config), '--case', 'fast', '--bag', str(bag))
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    # one line, and not the "domain N" line that comes once processes are about to start
    assert r.returncode == 2 and len(lines) == 1 and 'Traceback' not in r.stderr, r.stderr
    needle = {'misspelt_key': 'plant.safe_acton: unknown parameter (no node of the stack declares it); '
                              'did you mean plant.safe_action?',
              'rate_2e9': 'plant.rate_hz: expected a double in [1, 10000]',
              'bag_under_a_file': "--bag: cannot create", 'huge_key': 'more characters)'}[what]
    assert lines[0].startswith('robot-control run: ') and needle in lines[0], lines[0][:300]
    assert len(lines[0]) < 2100
    assert not bag.exists()


def test_declared_parameters_carry_the_schemas_description_and_range(ros: TestNode) -> None:
    """What `ros2 param describe` shows: the schema's description, constraints and ROS range;
    a live parameter has no ROS range (its refusal comes from the node's own validator)."""
    from robot_control.ros.node_params import declare
    node = ros.node
    declare(node, 'plant.rate_hz')
    declare(node, 'plant.substeps')
    declare(node, 'plant.damping', live=True)
    rate, sub, damping = (node.describe_parameter(n) for n in ('plant.rate_hz', 'plant.substeps',
                                                               'plant.damping'))
    assert rate.description == 'Integration and publishing rate (Hz)'
    assert (rate.floating_point_range[0].from_value, rate.floating_point_range[0].to_value) == (1.0, 10000.0)
    assert (sub.integer_range[0].from_value, sub.integer_range[0].to_value) == (1, 1000)
    assert not damping.floating_point_range and damping.additional_constraints == 'a double in [0, 1000000]'
    assert node.get_parameter('plant.rate_hz').value == 200.0

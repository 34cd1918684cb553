"""robot-control's argument handling (no DDS)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, '-m', 'robot_control.cli.main', *args], cwd=REPO,
                          capture_output=True,
                          text=True, timeout=60)


def test_topic_help_prints_the_topic_usage() -> None:
    r = cli('topic', '--help')
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith('usage: robot-control topic') and 'list' in r.stdout


def test_bag_info_help_prints_a_usage() -> None:
    r = cli('bag', 'info', '--help')
    assert r.returncode == 0 and 'usage: robot-control bag' in r.stdout, r.stdout + r.stderr


def test_run_help_lists_the_laws_and_the_given_configs_cases() -> None:
    from robot_control.core.laws import LAWS
    r = cli('run', 'config/lecture_2r.yaml', '--help')
    assert r.returncode == 0, r.stderr
    assert (all(law in r.stdout for law in LAWS)
            and 'default in config/lecture_2r.yaml: computed_torque' in r.stdout)
    assert 'cases in config/lecture_2r.yaml: excitation, fast, fast_x10, slow' in r.stdout
    effort = next(ln for ln in r.stdout.splitlines() if ln.startswith('laws for its effort plant: '))
    assert 'servo_plain' not in effort.split(' (')[0] and 'need plant.mode servo' in effort
    r = cli('run', 'config/five_axis.yaml', '--help')
    assert 'cases in config/five_axis.yaml: excitation, experiment' in r.stdout
    r = cli('run', '--help')
    assert r.returncode == 0 and 'name a params file before --help' in r.stdout


def test_run_refuses_a_bad_namespace_remap_and_domain_in_one_line() -> None:
    for args, needle in ((['--namespace', '9bad'], '--namespace'), (['--remap', '__ns:=/x'], '--remap'),
                         (['--domain-id', '0'], '--domain-id')):
        r = cli('run', 'config/lecture_2r.yaml', '--case', 'fast', *args)
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert r.returncode == 2 and len(lines) == 1 and needle in lines[0], (args, r.stderr)


def test_run_help_lists_only_the_servo_laws_for_a_servo_plant(tmp_path: Path) -> None:
    import yaml
    doc = yaml.safe_load((REPO / 'config' / 'five_axis.yaml').read_text())
    doc['/**']['ros__parameters'].setdefault('plant', {})['mode'] = 'servo'
    f = tmp_path / 'servo.yaml'
    f.write_text(yaml.safe_dump(doc))
    r = cli('run', str(f), '--help')
    assert r.returncode == 0, r.stderr
    assert ('laws for its servo plant: servo_plain, servo_pd_equivalent, servo_model_based (default'
            in r.stdout)

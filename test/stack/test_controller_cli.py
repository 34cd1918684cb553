"""`robot-control controller` (list, activate, deactivate, send-trajectory) as a user runs it:
subprocesses on a running lockstep stack (robot_control.testing) with a second controller."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from support.stack import CHILD_ENV, CONFIG, CONTROLLER, REPO, Launcher

from robot_control.testing import Stack

CTL = 'computed_torque_controller'
SECOND = 'pd_gravity_controller'


def cli(stack: Stack | None, *args: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    env = stack.env if stack is not None else {}
    if stack is not None:
        env['ROS_DOMAIN_ID'] = str(stack.domain_id)
    return subprocess.run([sys.executable, '-m', 'robot_control.cli.main', 'controller', *args],
                          env=env or None,
                          cwd=REPO, capture_output=True, text=True, timeout=timeout)


def goal_file(path: Path, names, points) -> Path:
    path.write_text(yaml.safe_dump({'joint_names': list(names), 'points': [
        {'time_from_start': t, 'positions': [float(x) for x in q]} for t, q in points]}))
    return path


def test_controller_cli_on_a_running_stack(tmp_path) -> None:
    with Stack(CONFIG, case='fast', law='computed_torque', mode='lockstep', mass_error=0.10, com_error=0.05,
               duration=0.0, work_dir=tmp_path / 'w') as stack:
        stack.add_controller(SECOND, 'pd_gravity')
        stack.states.wait_count(100, 120.0, 'states')
        r = cli(stack, 'list')
        assert r.returncode == 0, r.stderr
        assert r.stdout.splitlines() == [f'/{CTL}  active  law computed_torque',
                                         f'/{SECOND}  inactive  law pd_gravity']
        r = cli(stack, 'activate', SECOND, '--switch-from', CTL)
        assert r.returncode == 0, r.stderr
        assert f'/{CTL} deactivated, /{SECOND} activated' in r.stdout
        assert (stack.node.lifecycle_state(CTL), stack.node.lifecycle_state(SECOND)) == ('inactive', 'active')
        r = cli(stack, 'activate', SECOND)
        assert (r.returncode, r.stdout.strip()) == (0, f'/{SECOND} already active')
        r = cli(stack, 'activate', CTL, '--switch-from', SECOND)
        assert r.returncode == 0, r.stderr
        assert (stack.node.lifecycle_state(CTL), stack.node.lifecycle_state(SECOND)) == ('active', 'inactive')
        # a goal by script: accepted, then succeeded (the CLI waits for the goal_status result)
        q = np.array(stack.states.msgs[-1].position)
        good = goal_file(tmp_path / 'good.yaml', ['joint2', 'joint1'],
                         [(0.5, q[::-1] + 0.05), (1.0, q[::-1] + 0.1)])
        r = cli(stack, 'send-trajectory', str(good))
        assert r.returncode == 0, r.stdout + r.stderr
        lines = r.stdout.splitlines()
        assert (len(lines) == 2 and 'accepted: 2 points' in lines[0]
                and 'succeeded: within tolerance' in lines[1])
        # refused by the stack: exit 1, one line
        bad = goal_file(tmp_path / 'unknown.yaml', ['joint1', 'elbow'], [(1.0, [0.1, 0.2])])
        r = cli(stack, 'send-trajectory', str(bad))
        assert r.returncode == 1 and "rejected: goal has unknown joints ['elbow']" in r.stdout
        assert len(r.stderr.splitlines()) == 1 and 'did not succeed' in r.stderr
        r = cli(stack, 'deactivate', 'no_such_controller', '--timeout', '2')
        assert r.returncode == 1 and len(r.stderr.splitlines()) == 1 and 'no service' in r.stderr
        r = cli(stack, 'deactivate', CTL)
        assert (r.returncode, r.stdout.strip()) == (0, f'/{CTL} deactivated')
        assert stack.node.lifecycle_state(CTL) == 'inactive'
        r = cli(stack, 'deactivate', CTL)
        assert (r.returncode, r.stdout.strip()) == (0, f'/{CTL} already inactive')
        stack.stop()
        plant = stack.stats['sim_plant']
    assert plant['unpaired_commands'] == 0   # never two controllers active at once
    assert stack.stats[SECOND]['activations'] == 1 and stack.stats[CTL]['activations'] == 2


@pytest.mark.parametrize('text, why', [
    ('joint_names: [joint1]\npoints: [', 'not valid YAML'),
    ('- 1\n- 2\n', 'expected a mapping'),
    ('joint_names: [joint1]\npoints:\n  - {time_from_start: 1.0, positions: [.nan]}\n', 'NaN or inf'),
    ('joint_names: [joint1]\npoints:\n  - {time_from_start: 1.0, positions: [0.1]}\n'
     '  - {time_from_start: 0.5, positions: [0.2]}\n', 'not strictly increasing'),
    ('joint_names: [joint1]\npoints:\n  - {time_from_start: 1.0, positions: [0.1, 0.2]}\n', 'position'),
    ('joint_names: [joint1]\npoints:\n  - {time: 1.0, positions: [0.1]}\n', "unknown keys ['time']"),
    ('a: &x [1]\nb: *x\n', 'aliases'),
])
def test_bad_goal_files_are_one_line_and_exit_2(tmp_path, text, why) -> None:
    path = tmp_path / 'goal.yaml'
    path.write_text(text)
    r = cli(None, 'send-trajectory', str(path), timeout=60.0)   # refused before any DDS
    assert r.returncode == 2 and len(r.stderr.splitlines()) == 1 and why in r.stderr, r.stderr
    assert r.stdout == ''


def test_a_controller_whose_state_topic_is_not_known_is_listed_by_its_law(launch: Launcher) -> None:
    """`controller list` knows a controller by its ~/controller_state topic, or else by its
    controller.law: a node's topics are discovered apart from its services (Q27 listed one of
    two running controllers). Here the topic is remapped away, so only the law can tell."""
    ctl = launch.start(CTL, CONTROLLER, '-r', '~/controller_state:=/elsewhere')
    ctl.wait_log('activated')
    r = subprocess.run([sys.executable, '-m', 'robot_control.cli.main', 'controller', 'list'], env=CHILD_ENV,
                       cwd=REPO, capture_output=True, text=True, timeout=120.0)
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines() == [f'/{CTL}  active  law computed_torque']


def test_controller_cli_usage() -> None:
    r = cli(None, '--help', timeout=60.0)
    assert r.returncode == 0 and 'send-trajectory' in r.stdout and 'activate' in r.stdout
    r = cli(None, 'activate', timeout=60.0)                   # no NAME
    assert r.returncode == 2 and 'the following arguments are required: name' in r.stderr
    r = cli(None, 'send-trajectory', '/no/such/goal.yaml', timeout=60.0)
    assert r.returncode == 2 and len(r.stderr.splitlines()) == 1 and 'No such file' in r.stderr

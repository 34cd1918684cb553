"""The README's commands, run as written, in order, from a scratch folder that looks like a clone.

The folder links the repository's top-level entries (`.venv`, `.ci`, `config`, ...), so outputs
land in its own `out/` and `runs/`. The only change to a command is its `ROS_DOMAIN_ID=<n>`,
which becomes the test's private loopback domain. The suite's own command (the second line) is
checked against `.ci/run`, not run from inside the suite.
"""
from __future__ import annotations

import os
import re
import shlex
import signal
import subprocess
import time
from pathlib import Path

import pytest

from robot_control.ros import env as ros_env

REPO = Path(__file__).resolve().parents[2]
README = REPO / 'README.md'
pytestmark = pytest.mark.slow


def bash_blocks() -> list[list[str]]:
    """The README's ```bash blocks, as lists of command lines (comments and blanks dropped)."""
    blocks = re.findall(r'```bash\n(.*?)```', README.read_text(), flags=re.S)
    return [[ln for ln in b.splitlines() if ln.strip() and not ln.lstrip().startswith('#')] for b in blocks]


@pytest.fixture(scope='module')
def clone(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp('readme')
    for entry in REPO.iterdir():
        if entry.name not in ('.git', 'out', 'runs'):
            (d / entry.name).symlink_to(entry)
    return d


@pytest.fixture(scope='module')
def domain() -> int:
    d = ros_env.allocate_domain_id()
    yield d
    ros_env.release_domain_id(d)


def as_run(line: str, domain: int) -> str:
    return re.sub(r'ROS_DOMAIN_ID=\d+', f'ROS_DOMAIN_ID={domain}', line)


def shell(line: str, cwd: Path, env: dict[str, str],
          timeout: float = 200) -> subprocess.CompletedProcess[str]:
    return subprocess.run(['bash', '-c', line], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout)


def base_env() -> dict[str, str]:
    """The user's shell: no ROS variables of ours, so each command shows what it needs."""
    ours = ('ROS_', 'FASTRTPS_', 'FASTDDS_', 'RMW_')
    return {k: v for k, v in os.environ.items() if not k.startswith(ours)}


def test_the_two_commands_open_the_readme_and_ci_runs_the_second(clone: Path) -> None:
    first = bash_blocks()[0]
    assert len(first) == 2
    assert first[0].startswith('bash .ci/setup && ') and first[1].startswith('bash .ci/setup')
    assert first[1] in (REPO / '.ci' / 'run').read_text()
    done = shell(first[0], clone, base_env())
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert 'verdict: ok' in done.stdout and 'max |dq| 0.000e+00' in done.stdout, done.stdout


def test_the_commands_block_runs_as_written(clone: Path, domain: int) -> None:
    block = bash_blocks()[1]
    assert any('study lecture_2r' in ln for ln in block) and any('bag play' in ln for ln in block)
    for line in block:
        done = shell(as_run(line, domain), clone, base_env())
        allowed = (0, 3) if 'exit 3 if degraded' in line else (0,)
        assert done.returncode in allowed, (line, done.returncode, done.stdout[-1500:], done.stderr[-1500:])
    assert (clone / 'runs' / 'pd_rt' / 'metadata.yaml').is_file()
    assert list((clone / 'out' / 'report').glob('*.png'))


def _wait_for(line: str, cwd: Path, env: dict[str, str], needle: str, timeout: float = 30) -> str:
    deadline = time.monotonic() + timeout
    while True:
        done = shell(line, cwd, env, timeout=timeout)
        if done.returncode == 0 and needle in done.stdout:
            return done.stdout
        assert time.monotonic() < deadline, (line, done.returncode, done.stdout, done.stderr)
        time.sleep(0.5)


def test_a_running_stack_from_one_shell(clone: Path, domain: int) -> None:
    """The third block: `export`, two commands in the background (`&`), then the tools; `kill
    -INT %2 %1` ends both jobs. Each tool is retried while the stack it needs is still starting."""
    block = bash_blocks()[2]
    env = base_env()
    jobs: list[subprocess.Popen[str]] = []
    try:
        for line in block:
            line = as_run(line, domain)
            if line.startswith('export '):
                for assignment in shlex.split(line, comments=True)[1:]:
                    name, _, value = assignment.partition('=')
                    env[name] = value
                continue
            if line.startswith('kill '):
                assert shlex.split(line, comments=True) == ['kill', '-INT', '%2', '%1']
                for job in reversed(jobs):
                    job.send_signal(signal.SIGINT)
                codes = [job.wait(30) for job in reversed(jobs)]
                # the run (%1) says it was interrupted
                assert codes[1] == 130, jobs[0].stderr.read() if jobs[0].stderr else codes
                continue
            command = shlex.split(line, comments=True)
            if command[-1] == '&':
                jobs.append(subprocess.Popen(command[:-1], cwd=clone, env=env, stdout=subprocess.PIPE,
                                             stderr=subprocess.PIPE, text=True, start_new_session=True))
                continue
            if 'topic list' in line:
                _wait_for(line, clone, env, '/joint_states')
            elif 'controller list' in line:
                _wait_for(line, clone, env, 'pd_controller')
            else:
                done = shell(line, clone, env, timeout=60)
                assert done.returncode == 0, (line, done.returncode, done.stdout[-1500:], done.stderr[-1500:])
        assert len(jobs) == 2
    finally:
        for job in jobs:
            if job.poll() is None:
                job.kill()
                job.wait(10)
    assert (clone / 'runs' / 'slow' / 'metadata.yaml').is_file()

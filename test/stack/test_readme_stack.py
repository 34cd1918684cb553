"""The README's running-stack block, as written, from one shell (see test_readme.py)."""
from __future__ import annotations

import shlex
import signal
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest
from support.readme import as_run, base_env, bash_blocks, make_clone, shell, wait_for

from robot_control.ros import env as ros_env


@pytest.fixture
def clone(tmp_path: Path) -> Path:
    return make_clone(tmp_path)


@pytest.fixture
def domain() -> Iterator[int]:
    d = ros_env.allocate_domain_id()
    yield d
    ros_env.release_domain_id(d)


def _wait_or_dump(job: subprocess.Popen[str], timeout: float) -> int:
    """The job's exit code; if it hangs, fail with its threads' stacks (the runner dumps them on
    SIGUSR1) and its output."""
    try:
        return job.wait(timeout)
    except subprocess.TimeoutExpired:
        job.send_signal(signal.SIGUSR1)
        try:
            out, err = job.communicate(timeout=5)
        except subprocess.TimeoutExpired:
            job.kill()
            out, err = job.communicate()
        raise AssertionError(f'{job.args[:3]} did not exit within {timeout:g} s of SIGINT:\n'
                             f'{err[-6000:]}\n{out[-1500:]}') from None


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
                # bounded by the runner itself: 10 s a node, 30 s the recorder, then SIGTERM and SIGKILL
                codes = [_wait_or_dump(job, 90) for job in reversed(jobs)]
                # the run (%1) says it was interrupted
                assert codes[1] == 130, jobs[0].stderr.read() if jobs[0].stderr else codes
                continue
            command = shlex.split(line, comments=True)
            if command[-1] == '&':
                jobs.append(subprocess.Popen(command[:-1], cwd=clone, env=env, stdout=subprocess.PIPE,
                                             stderr=subprocess.PIPE, text=True, start_new_session=True))
                continue
            if 'topic list' in line:
                wait_for(line, clone, env, '/joint_states')
            elif 'controller list' in line:
                wait_for(line, clone, env, 'pd_controller')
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

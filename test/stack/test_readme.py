"""The README's commands, run as written, in order, from a scratch folder that looks like a clone.

The folder links the repository's top-level entries (`.venv`, `.ci`, `config`, ...), so outputs
land in its own `out/` and `runs/`. The only change to a command is its `ROS_DOMAIN_ID=<n>`,
which becomes the test's private loopback domain. The suite's own command (the second line) is
checked against `.ci/run`, not run from inside the suite. The blocks run one after the other,
on one worker: beside each other, the commands block's 1 kHz realtime line lost messages to the
offline studies' CPU and the running stack (Q11).
"""
from __future__ import annotations

import shlex
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from support.readme import (
    REPO,
    as_run,
    base_env,
    bash_blocks,
    commands_block,
    make_clone,
    run_lines,
    shell,
    wait_for,
)

from robot_control.ros import env as ros_env
from robot_control.testing.stack import report_logs


@pytest.fixture
def clone(tmp_path: Path) -> Path:
    return make_clone(tmp_path)


@pytest.fixture
def domain() -> Iterator[int]:
    d = ros_env.allocate_domain_id()
    yield d
    ros_env.release_domain_id(d)


def test_the_two_commands_open_the_readme_and_ci_runs_the_second(clone: Path) -> None:
    first = bash_blocks()[0]
    assert len(first) == 2
    assert first[0].startswith('bash .ci/setup && ') and first[1].startswith('bash .ci/setup')
    assert first[1] in (REPO / '.ci' / 'run').read_text()
    done = shell(first[0], clone, base_env())
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert 'verdict: ok' in done.stdout and 'max |dq| 0.000e+00' in done.stdout, done.stdout


def test_the_commands_block_runs_as_written(clone: Path, domain: int) -> None:
    """The block's stack and bag commands; its offline studies are the next test."""
    offline, stack = commands_block()
    assert any('study lecture_2r' in ln for ln in offline) and any('bag play' in ln for ln in stack)
    run_lines(stack, clone, domain)
    assert (clone / 'runs' / 'pd_rt' / 'metadata.yaml').is_file()
    assert list((clone / 'out' / 'report').glob('*.png'))


def test_the_offline_studies_run_as_written(clone: Path) -> None:
    offline, _ = commands_block()
    assert len(offline) == 2, offline
    run_lines(offline, clone)
    assert list((clone / 'out' / 'study').glob('*.png'))
    assert list((clone / 'out' / 'robustness').glob('*.png'))


def _job_output(clone: Path, n: int) -> Path:
    """The output file (stdout and stderr in one) of the block's n-th background job, %n."""
    return clone / f'job{n}.out'


def _output(path: Path, chars: int = 6000) -> str:
    return path.read_text(errors='replace')[-chars:]


def _wait_or_dump(job: subprocess.Popen[bytes], out: Path, timeout: float) -> int:
    """The job's exit code; if it hangs, fail with its threads' stacks (the runner dumps them on
    SIGUSR1) and its output."""
    try:
        return job.wait(timeout)
    except subprocess.TimeoutExpired:
        job.send_signal(signal.SIGUSR1)
        try:
            job.wait(5)
        except subprocess.TimeoutExpired:
            job.kill()
            job.wait()
        raise AssertionError(f'{job.args[:3]} did not exit within {timeout:g} s of SIGINT:\n'
                             f'{_output(out)}') from None


def _dump_failure(jobs: list[subprocess.Popen[bytes]], clone: Path) -> None:
    """After a failed line: stop the jobs as the block's last line does, then print their output and
    the node logs the runner saved with the bag (pytest shows them with the failure)."""
    for job in reversed(jobs):
        if job.poll() is None:
            job.send_signal(signal.SIGINT)
    for n, job in reversed(list(enumerate(jobs, 1))):
        try:
            job.wait(60)
        except subprocess.TimeoutExpired:
            job.kill()
            job.wait(10)
        print(f'--- {job.args[:3]} (exit {job.returncode}) ---\n{_output(_job_output(clone, n), 3000)}',
              file=sys.stderr)
    report_logs({log.name: log for log in sorted((clone / 'runs' / 'slow' / 'run').glob('*.log'))})


def test_a_running_stack_from_one_shell(clone: Path, domain: int) -> None:
    """The third block: `export`, two commands in the background (`&`), then the tools; `kill
    -INT %2 %1` ends both jobs. Each tool is retried while the stack it needs is still starting."""
    block = bash_blocks()[2]
    env = base_env()
    jobs: list[subprocess.Popen[bytes]] = []
    ok = False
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
                codes = [_wait_or_dump(job, _job_output(clone, n), 90)
                         for n, job in reversed(list(enumerate(jobs, 1)))]
                # the run (%1) says it was interrupted
                assert codes[1] == 130, _output(_job_output(clone, 1))
                continue
            command = shlex.split(line, comments=True)
            if command[-1] == '&':
                # output to a file: a pipe nobody reads fills up (64 kB) and blocks the node on a write
                with open(_job_output(clone, len(jobs) + 1), 'wb') as f:
                    jobs.append(subprocess.Popen(command[:-1], cwd=clone, env=env, stdout=f,
                                                 stderr=subprocess.STDOUT, start_new_session=True))
                continue
            if 'topic list' in line:
                wait_for(line, clone, env, '/joint_states')
            elif 'controller list' in line:
                wait_for(line, clone, env, 'pd_controller')
            else:
                done = shell(line, clone, env, timeout=60)
                assert done.returncode == 0, (line, done.returncode, done.stdout[-1500:], done.stderr[-1500:])
        assert len(jobs) == 2
        ok = True
    finally:
        if not ok:
            _dump_failure(jobs, clone)
        for job in jobs:
            if job.poll() is None:
                job.kill()
                job.wait(10)
    assert (clone / 'runs' / 'slow' / 'metadata.yaml').is_file()

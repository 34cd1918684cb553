"""The fork server starts a module as ``python -m`` would, and reports how it ended as Popen does."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from robot_control.launch.forkserver import ForkServer

TEST_DIR = Path(__file__).resolve().parent


@pytest.fixture
def server():
    env = dict(os.environ, PYTHONPATH=str(TEST_DIR))
    srv = ForkServer(env, ['json'])
    yield srv, env
    srv.close()


def _spawn(server, tmp_path: Path, *args: str, **env: str):
    srv, base = server
    log = tmp_path / 'log'
    with open(log, 'wb') as f:
        proc = srv.spawn('support.forked_child', list(args), dict(base, **env), f.fileno(), f.fileno(),
                         cwd=str(tmp_path))
    return proc, log


def test_a_child_runs_its_module_as_main_with_its_argv_env_and_cwd(server, tmp_path: Path) -> None:
    proc, log = _spawn(server, tmp_path, 'a', 'b c', FORKED_CHILD='yes', FORKED_CHILD_EXIT='3')
    assert proc.wait(30) == 3 == proc.returncode
    said = json.loads(log.read_text())
    assert said == {'argv': ['a', 'b c'], 'cwd': str(tmp_path), 'env': 'yes', 'name': '__main__'}


def test_a_child_shows_its_own_command_line_and_takes_signals_itself(server, tmp_path: Path) -> None:
    proc, log = _spawn(server, tmp_path, 'sleep', '30')
    deadline = time.monotonic() + 30
    while not log.read_text() and time.monotonic() < deadline:
        time.sleep(0.01)
    cmdline = Path(f'/proc/{proc.pid}/cmdline').read_bytes().rstrip(b'\0').split(b'\0')
    assert cmdline[:5] == [os.fsencode(sys.executable), b'-m', b'support.forked_child', b'sleep', b'30']
    assert proc.poll() is None
    with pytest.raises(subprocess.TimeoutExpired):
        proc.wait(0.05)
    os.kill(proc.pid, signal.SIGSTOP)   # by its pid, as the tests that stall a node do
    os.kill(proc.pid, signal.SIGCONT)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(30) == -signal.SIGINT  # as `python -m`: KeyboardInterrupt, then SIGINT
    assert 'KeyboardInterrupt' in log.read_text()


def test_a_killed_child_reports_its_signal(server, tmp_path: Path) -> None:
    proc, _ = _spawn(server, tmp_path, 'sleep', '30')
    proc.kill()
    assert proc.wait(30) == -signal.SIGKILL


def test_closing_the_server_stops_the_children_still_running(server, tmp_path: Path) -> None:
    srv, _ = server
    proc, _ = _spawn(server, tmp_path, 'sleep', '60')
    srv.close()
    assert srv.proc.returncode == 0
    deadline = time.monotonic() + 10
    while Path(f'/proc/{proc.pid}').exists() and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not Path(f'/proc/{proc.pid}').exists(), 'a child outlived its server'



def test_a_pid_given_again_is_a_new_child(server, tmp_path: Path) -> None:
    # the kernel reuses pids (pid_max is 32768 here): an exit filed under a pid by an earlier child
    # must not be taken for a newer child's (seen: a SIGSTOP skipped, as if the child had ended)
    srv, _ = server
    pid_max = int(Path('/proc/sys/kernel/pid_max').read_text())
    srv._exits.update(dict.fromkeys(range(1, pid_max + 1), 0))   # every pid "reaped" before
    proc, _ = _spawn(server, tmp_path, 'sleep', '30')
    assert proc.poll() is None
    proc.send_signal(signal.SIGKILL)
    assert proc.wait(30) == -signal.SIGKILL

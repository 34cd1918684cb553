"""Tests of robot_control.ros.realtime.

Whatever really changes scheduling runs in a child process (`_child`), so this test process is
never made real-time; the in-process tests replace os.sched_setscheduler and mlockall with spies.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from robot_control.ros import realtime

REPO = Path(__file__).resolve().parents[1]

# The child: 2 extra threads blocked on an Event exist before apply_realtime (as DDS threads
# exist before a node applies it); then it reports the result and every thread's scheduling.
CHILD = r'''
import dataclasses, json, os, resource, sys, threading, time
from robot_control.ros import realtime
args = json.loads(sys.argv[1])
if args['no_rtprio']:  # an rtprio limit would let it through without CAP_SYS_NICE
    resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
stop = threading.Event()
workers = [threading.Thread(target=stop.wait) for _ in range(2)]
for w in workers:
    w.start()
before = os.sched_getscheduler(0)
r = realtime.apply_realtime(args['priority'], args['cpus'])
out = {'result': dataclasses.asdict(r), 'before': before, 'threads': {}}
for tid in sorted(int(t) for t in os.listdir('/proc/self/task')):
    out['threads'][tid] = [os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority,
                           sorted(os.sched_getaffinity(tid))]
if args['idle']:  # an idle real-time process must sleep, not spin
    t0, w0 = time.process_time(), time.monotonic()
    threading.Event().wait(1.0)
    out['idle_cpu'], out['idle_wall'] = time.process_time() - t0, time.monotonic() - w0
stop.set()
for w in workers:
    w.join()
out['still_running'] = sum(range(1000)) == 499500  # it goes on after a refusal
print(json.dumps(out))
'''


def _child(priority: int, cpus: list[int] | None = None, idle: bool = False, prefix: list[str] | None = None,
           no_rtprio: bool = False) -> dict[str, Any]:
    args = json.dumps({'priority': priority, 'cpus': cpus or [], 'idle': idle, 'no_rtprio': no_rtprio})
    env = {**os.environ, 'PYTHONPATH': os.pathsep.join([str(REPO), os.environ.get('PYTHONPATH', '')])}
    proc = subprocess.run([*(prefix or []), sys.executable, '-c', CHILD, args], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _require_realtime(out: dict[str, Any]) -> None:
    """Skip when this machine does not allow SCHED_FIFO; any other non-applied result fails."""
    r = out['result']
    if not r['applied'] and ('not permitted' in r['message'] or 'refused' in r['message']):
        pytest.skip(f'SCHED_FIFO not available on this machine: {r["message"]}')
    assert r['applied'], r['message']


# -- validate ------------------------------------------------------------------------------

@pytest.mark.parametrize('priority, cpus', [
    (-1, []), (100, []), (1.5, []), (True, []), ('x', []),
    (50, [0, 0]), (50, [os.cpu_count()]), (50, [-1]), (50, [True]),
])
def test_validate_rejects(priority, cpus):
    with pytest.raises(ValueError) as e:
        realtime.validate(priority, cpus)
    assert '\n' not in str(e.value)


@pytest.mark.parametrize('priority, cpus', [(0, []), (50, []), (50, [0]), (99, [0])])
def test_validate_accepts(priority, cpus):
    realtime.validate(priority, cpus)


def test_apply_validates_first(monkeypatch):
    calls: list[tuple] = []
    monkeypatch.setattr(realtime.os, 'sched_setscheduler', lambda *a: calls.append(a))
    with pytest.raises(ValueError):
        realtime.apply_realtime(100)
    assert calls == []


# -- rt_throttling_us ----------------------------------------------------------------------

def test_rt_throttling_us_reads_proc_file(tmp_path, monkeypatch):
    f = tmp_path / 'sched_rt_runtime_us'
    monkeypatch.setattr(realtime, 'RT_RUNTIME_PATH', str(f))
    assert realtime.rt_throttling_us() is None  # missing
    f.write_text('-1\n')
    assert realtime.rt_throttling_us() == -1
    f.write_text('garbage\n')
    assert realtime.rt_throttling_us() is None


# -- in-process, with spies (nothing really changes) ---------------------------------------

def test_permission_error_falls_back(monkeypatch):
    def refuse(*a):
        raise PermissionError(1, 'Operation not permitted')
    locks: list[int] = []
    monkeypatch.setattr(realtime, 'rt_throttling_us', lambda: 950000)
    monkeypatch.setattr(realtime.os, 'sched_setscheduler', refuse)
    monkeypatch.setattr(realtime, '_mlockall', lambda: locks.append(1))
    r = realtime.apply_realtime(50)
    assert (r.requested, r.applied, r.memory_locked, r.cpus) == (50, False, False, ())
    assert 'priority 50 not permitted' in r.message and 'Operation not permitted' in r.message
    assert '\n' not in r.message
    assert locks == []  # memory is locked only once real-time is on


def test_later_thread_failure_is_counted(monkeypatch):
    pid = os.getpid()
    calls: list[int] = []

    def set_main_only(tid, policy, param):
        calls.append(tid)
        if tid != pid:
            raise PermissionError(1, 'Operation not permitted')
    monkeypatch.setattr(realtime, 'rt_throttling_us', lambda: 950000)
    monkeypatch.setattr(realtime, '_thread_ids', lambda: [pid, 1_000_001, 1_000_002])
    monkeypatch.setattr(realtime.os, 'sched_setscheduler', set_main_only)
    monkeypatch.setattr(realtime, '_mlockall', lambda: None)
    r = realtime.apply_realtime(50)
    assert r.applied and r.memory_locked
    assert sorted(calls) == [pid, 1_000_001, 1_000_002]
    assert 'on 1 thread (2 threads failed' in r.message and '\n' not in r.message


def test_mlockall_failure_is_reported(monkeypatch):
    monkeypatch.setattr(realtime, 'rt_throttling_us', lambda: 950000)
    monkeypatch.setattr(realtime.os, 'sched_setscheduler', lambda *a: None)
    monkeypatch.setattr(realtime, '_mlockall', lambda: '[Errno 12] Cannot allocate memory')
    r = realtime.apply_realtime(50)
    assert r.applied and not r.memory_locked
    assert 'memory not locked ([Errno 12]' in r.message


def test_refused_when_rt_throttling_is_off(monkeypatch):
    calls: list[tuple] = []
    monkeypatch.setattr(realtime, 'rt_throttling_us', lambda: -1)
    monkeypatch.setattr(realtime.os, 'sched_setscheduler', lambda *a: calls.append(a))
    r = realtime.apply_realtime(50)
    assert not r.applied and not r.memory_locked
    assert 'throttling' in r.message and 'refused' in r.message and '\n' not in r.message
    assert calls == []


# -- in a child process (real scheduling changes) ------------------------------------------

def test_priority_zero_changes_nothing():
    out = _child(0)
    assert out['result'] == {'requested': 0, 'applied': False, 'cpus': [], 'memory_locked': False,
                             'message': ''}
    assert all(policy == out['before'] for policy, _, _ in out['threads'].values())


def test_priority_zero_with_cpus_pins_every_thread():
    cpu = (os.cpu_count() or 1) - 1
    out = _child(0, cpus=[cpu])
    r = out['result']
    assert (r['applied'], r['cpus']) == (False, [cpu])
    assert f'cpus [{cpu}]' in r['message']
    assert len(out['threads']) >= 3  # main + the 2 workers
    assert all(aff == [cpu] for _, _, aff in out['threads'].values())
    assert all(policy == out['before'] for policy, _, _ in out['threads'].values())


def test_fifo_on_every_thread_and_memory_locked():
    out = _child(50)
    _require_realtime(out)
    r = out['result']
    assert len(out['threads']) >= 3
    for tid, (policy, prio, _) in out['threads'].items():
        assert (policy, prio) == (os.SCHED_FIFO, 50), f'thread {tid}'
    assert r['memory_locked'], r['message']
    assert r['message'].startswith(f'real-time: SCHED_FIFO priority 50 on {len(out["threads"])} threads')
    assert 'memory locked' in r['message']


@pytest.mark.skipif(shutil.which('setpriv') is None, reason='setpriv (util-linux) is not installed')
@pytest.mark.root
@pytest.mark.skipif(os.geteuid() != 0, reason='dropping CAP_SYS_NICE with setpriv needs root')
def test_fallback_without_cap_sys_nice():
    out = _child(50, prefix=['setpriv', '--inh-caps=-sys_nice', '--bounding-set=-sys_nice'], no_rtprio=True)
    r = out['result']
    assert not r['applied'] and not r['memory_locked']
    assert 'not permitted' in r['message'] and '\n' not in r['message']
    assert out['still_running']
    for tid, (policy, _, _) in out['threads'].items():
        assert policy == os.SCHED_OTHER, f'thread {tid}'


def test_idle_realtime_process_sleeps():
    out = _child(50, idle=True)
    _require_realtime(out)
    assert out['idle_wall'] >= 0.9  # it really waited
    assert out['idle_cpu'] < 0.05

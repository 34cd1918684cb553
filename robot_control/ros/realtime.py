"""realtime: give a node process real-time scheduling, as ros2_control's controller_manager does.

`apply_realtime(50)` sets SCHED_FIFO priority 50 on every thread of the process and locks its
memory (mlockall), like controller_manager's `thread_priority: 50` and `lock_memory: true`;
`cpus` optionally pins every thread to those CPUs. Every thread, not only the caller: DDS has
already started its own (Fast DDS receive threads, for one) by the time a node is constructed,
and only threads created later inherit the policy from their creator.

It never fails the run: without permission the process keeps normal priority and says so in
one log line. It refuses when the kernel's RT throttling is off (`sched_rt_runtime_us = -1`):
a busy SCHED_FIFO thread would never yield, and on a 2-core machine two of them freeze it;
that setting is the operator's to change, never ours. No rclpy at import (plain stdlib), so
it is usable and testable without ROS. See docs/timing.md (real-time priority).
"""
from __future__ import annotations

import ctypes
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from robot_control.core.validation import ConfigError
from robot_control.ros.node_params import declare, str_list

if TYPE_CHECKING:
    from rclpy.node import Node

MAX_PRIORITY = 99  # SCHED_FIFO range on Linux is 1..99; 0 means "off" here
RT_RUNTIME_PATH = '/proc/sys/kernel/sched_rt_runtime_us'

# <sys/mman.h> values of the generic Linux ABI (x86, arm, arm64, riscv).
_MCL_CURRENT = 1
_MCL_FUTURE = 2


@dataclass(frozen=True)
class RealtimeResult:
    requested: int            # priority asked for (0 = off)
    applied: bool             # SCHED_FIFO is now set on every thread of the process
    cpus: tuple[int, ...]     # affinity now in force (empty when not changed)
    memory_locked: bool
    message: str              # one line for the log; '' when priority 0 and no cpus


def validate(priority: int, cpus: Sequence[int]) -> None:
    """Raise ValueError with a one-line reason unless `priority` and `cpus` are usable."""
    # bool is an int subclass; `True` as a priority is a config mistake, not priority 1.
    if not isinstance(priority, int) or isinstance(priority, bool) or not 0 <= priority <= MAX_PRIORITY:
        raise ValueError(f'real-time priority must be an int 0..{MAX_PRIORITY} (0 = off), got {priority!r}')
    n = os.cpu_count() or 1
    for c in cpus:
        if not isinstance(c, int) or isinstance(c, bool) or not 0 <= c < n:
            raise ValueError(f'cpus must be ints in 0..{n - 1} (this machine has {n}), got {c!r}')
    if len(set(cpus)) != len(cpus):
        raise ValueError(f'cpus must be distinct, got {list(cpus)}')


def rt_throttling_us() -> int | None:
    """The kernel's RT runtime per period in microseconds (-1 = throttling off); None if unreadable."""
    try:
        with open(RT_RUNTIME_PATH) as f:
            return int(f.read().strip())
    except (OSError, ValueError):
        return None


def _thread_ids() -> list[int]:
    """Every thread of this process, the main thread (tid == pid) first."""
    pid = os.getpid()
    try:
        tids = {int(t) for t in os.listdir('/proc/self/task')}
    except OSError:  # no /proc: at least the main thread
        return [pid]
    return [pid] + sorted(tids - {pid})


def _mlockall() -> str | None:
    """Lock current and future memory (no page faults in the loop); the error text, or None."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
            err = ctypes.get_errno()
            return str(OSError(err, os.strerror(err)))
    except (OSError, AttributeError) as e:  # no libc / no mlockall symbol
        return str(e)
    return None


def _set_affinity(cpus: Sequence[int]) -> tuple[tuple[int, ...], str]:
    """Pin every thread to `cpus`: (affinity now in force, or () on failure; message part)."""
    shown = list(cpus)
    try:
        for tid in _thread_ids():
            try:
                os.sched_setaffinity(tid, cpus)
            except ProcessLookupError:  # the thread ended since we listed it
                pass
        return tuple(sorted(os.sched_getaffinity(0))), f'cpus {shown}'
    except OSError as e:
        return (), f'cpus {shown} not set ({e})'


def _set_fifo(priority: int) -> tuple[int, int, str]:
    """SCHED_FIFO on every thread: (threads set, threads failed, first error text).

    A failure on the main thread stops at once, with nothing changed. Threads started while we
    iterate are picked up by listing again: a thread not yet set may have spawned them.
    """
    param = os.sched_param(priority)
    pid = os.getpid()
    seen: set[int] = set()
    done = failed = 0
    first_error = ''
    for _ in range(3):  # bounded: a process that keeps spawning threads cannot keep us here
        todo = [t for t in _thread_ids() if t not in seen]
        if not todo:
            break
        seen.update(todo)
        for tid in todo:
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO, param)
                done += 1
            except ProcessLookupError:  # the thread ended since we listed it
                pass
            except OSError as e:  # PermissionError is an OSError
                if tid == pid:
                    return 0, 1, str(e)
                failed += 1
                first_error = first_error or str(e)
    return done, failed, first_error


def _threads(n: int) -> str:
    return f'{n} thread' if n == 1 else f'{n} threads'


def apply_realtime(priority: int, cpus: Sequence[int] = (), lock_memory: bool = True) -> RealtimeResult:
    """Make this process real-time (see the module docstring); never raises but for bad arguments."""
    validate(priority, cpus)
    cpus_now: tuple[int, ...] = ()
    notes: list[str] = []
    if cpus:
        cpus_now, note = _set_affinity(cpus)
        notes.append(note)

    def result(applied: bool, locked: bool, head: str) -> RealtimeResult:
        message = ', '.join(p for p in [head, *notes] if p)
        return RealtimeResult(priority, applied, cpus_now, locked, message)

    if priority == 0:
        return result(False, False, 'real-time: off' if notes else '')
    if rt_throttling_us() == -1:
        return result(False, False, f'real-time priority {priority} refused: kernel RT throttling is off '
                                    f'({RT_RUNTIME_PATH} = -1), a SCHED_FIFO busy loop could freeze the '
                                    'machine; running at normal priority')
    done, failed, error = _set_fifo(priority)
    if done == 0:
        return result(False, False, f'real-time priority {priority} not permitted ({error}): running at '
                                    'normal priority (grant CAP_SYS_NICE or an rtprio limit)')
    head = f'real-time: SCHED_FIFO priority {priority} on {_threads(done)}'
    if failed:
        head += f' ({_threads(failed)} failed: {error})'
    locked = False
    if lock_memory:
        lock_error = _mlockall()
        locked = lock_error is None
        notes.insert(0, 'memory locked' if locked else f'memory not locked ({lock_error})')
    return result(True, locked, head)


def realtime_scheduling(node: Node) -> None:
    """SCHED_FIFO at `realtime_priority` (0: off), memory locked, optional CPU affinity; one log line.

    Not permitted (no CAP_SYS_NICE or rtprio limit) is a warning and the node runs on at
    normal priority. Nothing here may busy-wait: every loop of ours blocks in rcl's wait.
    """
    for name in ('realtime_priority', 'realtime_cpus', 'realtime_lock_memory'):  # as the schema gives them
        # a stack node has declared them already (declare_parameters); bag_replay has not
        declare(node, name)
    prio = node.get_parameter('realtime_priority').value
    raw = node.get_parameter('realtime_cpus').value
    try:  # "1", "0,1", 1 or [0, 1]
        if isinstance(raw, int) and not isinstance(raw, bool):
            cpus = [raw]
        elif isinstance(raw,
                        (list, tuple)) and all(isinstance(c, int) and not isinstance(c, bool) for c in raw):
            cpus = list(raw)
        else:
            cpus = [int(c) for c in str_list(raw, 'realtime_cpus')]
        validate(prio, cpus)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f'realtime_priority/realtime_cpus: {exc}') from None
    result = apply_realtime(prio, cpus, bool(node.get_parameter('realtime_lock_memory').value))
    if result.message:
        log = node.get_logger()
        (log.info if result.applied or not prio else log.warning)(result.message)

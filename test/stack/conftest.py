"""Fixtures for tests that run the stack's nodes as real processes over DDS.

Loopback only, on a private domain: at import time (before anything can ``rclpy.init``) this
module takes a domain id for the whole test session from ``ros_env.allocate_domain_id()``,
puts ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and that ``ROS_DOMAIN_ID`` (and the rest of
``ros_env.ros_environment``'s DDS settings) into ``os.environ`` of the test process, and gives
every child process the full ``ros_environment(DOMAIN_ID)``.  The id is released at session end.

* :class:`NodeProcess` / the ``launch`` fixture: a node as a subprocess, its output in a log
  file, bounded waits on its log; every process is killed at fixture teardown.
* :class:`RosHarness` / the ``ros`` fixture: one rclpy context for the session (``rclpy.init``
  once), spun in a background thread, and a fresh test node per test (destroyed at teardown,
  so no publisher or subscription of one test is seen by the nodes of the next).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest

from robot_control import ros_env

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / 'config' / 'lecture_2r.yaml'

CONTROLLER = 'robot_control.nodes.computed_torque_controller'
PLANT = 'sim_bridge.sim_plant'
TRAJECTORY = 'robot_control.nodes.trajectory_publisher'
RECORDER = 'robot_control.nodes.bag_recorder'

#: Generous bound for a node process to start, discover its peers and do its first thing.
START_TIMEOUT = 30.0

# --- the session's private, loopback-only domain (set before any rclpy.init) -----------------
DOMAIN_ID = ros_env.allocate_domain_id()
CHILD_ENV = ros_env.ros_environment(DOMAIN_ID)
for _var in ('ROS_LOCALHOST_ONLY', 'ROS_STATIC_PEERS', 'ROS_DISCOVERY_SERVER', 'ROS_SUPER_CLIENT',
             'FASTDDS_ENVIRONMENT_FILE'):
    os.environ.pop(_var, None)
for _var in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID', 'RMW_IMPLEMENTATION',
             'FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE', 'AMENT_PREFIX_PATH',
             'RCUTILS_COLORIZED_OUTPUT', 'RCUTILS_CONSOLE_OUTPUT_FORMAT'):
    os.environ[_var] = CHILD_ENV[_var]
ros_env.require_loopback()


@pytest.fixture(scope='session', autouse=True)
def ros_domain() -> Iterator[int]:
    """The session's domain id; released when the session ends."""
    yield DOMAIN_ID
    if _harness is not None:
        _harness.shutdown()
    ros_env.release_domain_id(DOMAIN_ID)


def wait_until(pred: Callable[[], Any], timeout: float, what: str, poll: float = 0.01) -> Any:
    """Poll ``pred`` until it returns something truthy (returned) or fail after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        value = pred()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f'timed out after {timeout:g} s waiting for {what}')
        time.sleep(poll)


# --- node processes -------------------------------------------------------------------------

class NodeProcess:
    """One node (``python -m module --ros-args ...``) with stdout+stderr in ``log_path``."""

    def __init__(self, name: str, module: str, ros_args: Sequence[str], log_path: Path,
                 env: dict[str, str] | None = None) -> None:
        self.name, self.log_path = name, Path(log_path)
        self.cmd = [sys.executable, '-m', module, '--ros-args', *map(str, ros_args)]
        self._log = open(self.log_path, 'wb')
        self.proc = subprocess.Popen(self.cmd, env=CHILD_ENV if env is None else env, cwd=REPO,
                                     stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        self.started = time.monotonic()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def running(self) -> bool:
        return self.proc.poll() is None

    def output(self) -> str:
        return self.log_path.read_text(errors='replace')

    def lines(self, substring: str) -> list[str]:
        return [ln for ln in self.output().splitlines() if substring in ln]

    def tail(self, n: int = 15) -> str:
        return '\n'.join(self.output().splitlines()[-n:])

    def wait_log(self, substring: str, timeout: float = START_TIMEOUT, count: int = 1) -> list[str]:
        """Wait until the log has at least ``count`` lines containing ``substring``."""
        deadline = time.monotonic() + timeout
        while True:
            found = self.lines(substring)
            if len(found) >= count:
                return found
            if not self.running():
                found = self.lines(substring)  # the last lines may have landed just now
                if len(found) >= count:
                    return found
                raise AssertionError(f'{self.name} exited ({self.proc.returncode}) before logging '
                                     f'{substring!r} x{count}:\n{self.tail()}')
            if time.monotonic() > deadline:
                raise AssertionError(f'{self.name}: no {substring!r} x{count} in its log within {timeout:g} s:\n'
                                     f'{self.tail()}')
            time.sleep(0.02)

    def wait(self, timeout: float = START_TIMEOUT) -> int:
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(f'{self.name} still running after {timeout:g} s:\n{self.tail()}') from None

    def send(self, sig: int) -> None:
        if self.running():
            self.proc.send_signal(sig)

    def stop(self, sig: int = signal.SIGINT, timeout: float = 15.0) -> int:
        """Signal, wait (bounded), SIGKILL if it hangs; returns the exit code."""
        self.send(sig)
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._log.close()
        return int(self.proc.returncode)

    def kill(self) -> None:
        if self.running():
            self.proc.kill()
        self.proc.wait()
        self._log.close()


class Launcher:
    """Starts node processes with logs under ``log_dir``; ``close()`` kills what still runs."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.procs: list[NodeProcess] = []

    def start(self, name: str, module: str, *ros_args: Any, params: Sequence[Path | str] = (CONFIG,)) -> NodeProcess:
        args: list[str] = []
        for p in params:
            args += ['--params-file', str(p)]
        args += [str(a) for a in ros_args]
        n = sum(1 for p in self.procs if p.name == name)
        proc = NodeProcess(name, module, args, self.log_dir / f'{name}{"" if n == 0 else f"_{n}"}.log')
        self.procs.append(proc)
        return proc

    def close(self) -> None:
        for p in self.procs:
            if p.running():
                p.stop(signal.SIGINT, timeout=5.0)
            else:
                p.kill()  # reaps and closes the log


@pytest.fixture
def launch(tmp_path: Path) -> Iterator[Launcher]:
    launcher = Launcher(tmp_path / 'logs')
    try:
        yield launcher
    finally:
        launcher.close()


@pytest.fixture(scope='module')
def module_launch(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Launcher]:
    launcher = Launcher(tmp_path_factory.mktemp('logs'))
    try:
        yield launcher
    finally:
        launcher.close()


# --- the test process's own rclpy node ------------------------------------------------------

class Collector:
    """Subscription callback that keeps (monotonic receive time, message); waits are bounded."""

    def __init__(self, on_message: Callable[[Any], None] | None = None) -> None:
        self.cond = threading.Condition()
        self.items: list[tuple[float, Any]] = []
        self.on_message = on_message

    def __call__(self, msg: Any) -> None:
        with self.cond:
            self.items.append((time.monotonic(), msg))
            self.cond.notify_all()
        if self.on_message is not None:
            self.on_message(msg)

    @property
    def msgs(self) -> list[Any]:
        with self.cond:
            return [m for _, m in self.items]

    def __len__(self) -> int:
        with self.cond:
            return len(self.items)

    def wait(self, pred: Callable[[list[Any]], Any], timeout: float, what: str) -> Any:
        """Wait until ``pred(msgs)`` is truthy and return its value, or fail after ``timeout``."""
        deadline = time.monotonic() + timeout
        with self.cond:
            while True:
                value = pred([m for _, m in self.items])
                if value:
                    return value
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f'timed out after {timeout:g} s waiting for {what} '
                                         f'({len(self.items)} messages received)')
                self.cond.wait(min(left, 0.1))

    def wait_count(self, n: int, timeout: float, what: str = 'messages') -> list[Any]:
        self.wait(lambda m: len(m) >= n, timeout, f'{n} {what}')
        return self.msgs


class TestNode:
    """A node of the test process (spun by the session's background executor)."""

    __test__ = False  # not a pytest class

    def __init__(self, harness: RosHarness, name: str) -> None:
        import rclpy
        self.harness = harness
        self.node = rclpy.create_node(name, context=harness.context)
        harness.executor.add_node(self.node)

    def publisher(self, msg_type: Any, topic: str, qos: Any) -> Any:
        return self.node.create_publisher(msg_type, topic, qos)

    def collect(self, msg_type: Any, topic: str, qos: Any,
                on_message: Callable[[Any], None] | None = None) -> Collector:
        col = Collector(on_message)
        self.node.create_subscription(msg_type, topic, col, qos)
        return col

    def destroy(self) -> None:
        self.harness.executor.remove_node(self.node)
        self.node.destroy_node()


class RosHarness:
    """rclpy initialized once, on the session's domain, in its own context."""

    def __init__(self) -> None:
        ros_env.require_loopback()
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=DOMAIN_ID)
        self.executor = SingleThreadedExecutor(context=self.context)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, name='ros-test-executor', daemon=True)
        self.thread.start()
        self.count = 0

    def _spin(self) -> None:
        while not self._stop.is_set() and self.context.ok():
            self.executor.spin_once(timeout_sec=0.02)

    def node(self, prefix: str = 'stack_test') -> TestNode:
        self.count += 1
        return TestNode(self, f'{prefix}_{os.getpid()}_{self.count}')

    def shutdown(self) -> None:
        self._stop.set()
        self.thread.join(5.0)
        self.executor.shutdown()
        self.context.try_shutdown()


_harness: RosHarness | None = None


def harness() -> RosHarness:
    global _harness
    if _harness is None:
        _harness = RosHarness()
    return _harness


@pytest.fixture
def ros() -> Iterator[TestNode]:
    """A fresh node in the test process; destroyed (with all its endpoints) at teardown."""
    node = harness().node()
    try:
        yield node
    finally:
        node.destroy()


@pytest.fixture(scope='module')
def module_ros() -> Iterator[TestNode]:
    node = harness().node('stack_test_mod')
    try:
        yield node
    finally:
        node.destroy()


def write_yaml(path: Path, data: Any) -> Path:
    import yaml
    path.write_text(yaml.safe_dump(data))
    return path


def params_override(path: Path, node: str, params: dict[str, Any]) -> Path:
    """A params file that sets ``params`` (nested) for ``node``."""
    return write_yaml(path, {node: {'ros__parameters': params}})


def class_rig(tmp_path_factory: pytest.TempPathFactory, name: str,
              make: Callable[[Launcher, TestNode, Path], Any]) -> Iterator[Any]:
    """A rig (``make(launcher, node, stats_path)``) with its own launcher and test node, for a
    class-scoped fixture: both are closed when the class is done."""
    d = tmp_path_factory.mktemp(name)
    launcher, node = Launcher(d / 'logs'), harness().node(name)
    try:
        yield make(launcher, node, d / 'controller.json')
    finally:
        launcher.close()
        node.destroy()

"""Launch-free test scripts: the stack's real nodes, started and checked from your own pytest.

A :class:`Stack` starts the nodes of ``robot-control run`` (or some of them) as processes, as
the runner does, on a private loopback-only domain of its own (never 0). Its test node
(:class:`TestNode`, ``stack.node``) reads states, commands and tracking errors from step 0 on,
publishes, sets and reads parameters, drives lifecycles and sends trajectory goals; the stack
stops as the runner does and leaves a finalised bag::

    with Stack('config/lecture_2r.yaml', case='fast', bag=tmp_path / 'bag') as stack:
        stack.wait_done()
        assert stack.tracking()['max_joint_error'] < 0.01

Also public: RosHarness, Collector, Launcher / NodeProcess, wait_until, process_environment and
the ``ros_stack`` fixture (docs/testing.md). Namespaced stacks and remaps: use runner.run.
"""
from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from robot_control.core.validation import ConfigError
from robot_control.launch import NODES, forkserver, runner
from robot_control.params.config import build_model, case_duration, merge_params, resolve_params_file
from robot_control.params.schema import ParamsFile, check_params_file, read_checked
from robot_control.ros import env as ros_env

__all__ = ['Stack', 'StackError', 'TestNode', 'Collector', 'RosHarness', 'Launcher', 'NodeProcess',
           'wait_until', 'process_environment', 'goal_msg', 'collect_qos', 'STACK_NODES', 'START_TIMEOUT',
           'REPLY_TIMEOUT']

#: The stack's nodes, in the order the runner starts them.
STACK_NODES: tuple[str, ...] = tuple(runner.NODES)
#: Generous bound for a node process to start, discover its peers and do its first thing.
START_TIMEOUT = 30.0
#: Bound for one service call (a parameter set or get) to be answered.
REPLY_TIMEOUT = 10.0
#: The test node's executor serves its timers, events and the rest at least this often (s).
HARNESS_ROUND_S = 0.02

_PLANT, _CONTROLLER, _TRAJECTORY, _RECORDER = ('sim_plant', 'computed_torque_controller',
                                               'trajectory_publisher',
                                               'bag_recorder')


class StackError(AssertionError):
    """The stack did not do what was waited for; the text names the node and ends with its log.
    An AssertionError, so pytest reports it as a test failure."""


def wait_until(pred: Callable[[], Any], timeout: float, what: str, poll: float = 0.01) -> Any:
    """Poll ``pred`` until it returns something truthy (returned) or fail after ``timeout`` s.

    >>> wait_until(lambda: 42, 1.0, 'the answer')
    42
    """
    deadline = time.monotonic() + timeout
    while True:
        value = pred()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f'timed out after {timeout:g} s waiting for {what}')
        time.sleep(poll)


def process_environment(domain_id: int, *, set_domain: bool = True) -> dict[str, str]:
    """Make this process fit for DDS on ``domain_id`` (loopback only) and return the complete
    environment for its child processes (:func:`robot_control.ros.env.ros_environment`).

    Call it before the first ``rclpy.init``: the discovery range and the Fast DDS profile are
    read from ``os.environ`` then. ``set_domain=False`` leaves ``ROS_DOMAIN_ID`` as it is (the
    contexts made here get their domain explicitly), unless it is unset or invalid.
    """
    env = ros_env.ros_environment(domain_id)
    ros_env.use_environment(env)
    if set_domain or ros_env.check_loopback({**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}):
        os.environ['ROS_DOMAIN_ID'] = env['ROS_DOMAIN_ID']
    ros_env.require_loopback()
    return env


# --- node processes -------------------------------------------------------------------------

def log_tail(path: Path, n: int = 15) -> str:
    """The last ``n`` lines of a node's log file ('' if it cannot be read)."""
    try:
        return '\n'.join(path.read_text(errors='replace').splitlines()[-n:])
    except OSError:
        return ''


def report_logs(logs: Mapping[str, Path], n: int = 25) -> None:
    """Each log's last ``n`` lines on stderr, under its name: what a failed test shows (pytest
    prints a failed test's stderr with it)."""
    for name, path in logs.items():
        print(f'--- {name} (the end of its log) ---\n{log_tail(path, n)}', file=sys.stderr)


class NodeProcess:
    """One node (``python -m module --ros-args ...``) with stdout+stderr in ``log_path``.

    ``env`` is the child's whole environment (from :func:`process_environment`); waits on
    its log are bounded and fail with the log's tail.
    """

    def __init__(self, name: str, module: str, ros_args: Sequence[Any], log_path: Path,
                 env: Mapping[str, str], cwd: Path | None = None) -> None:
        self.name, self.log_path = name, Path(log_path)
        self.cmd = [sys.executable, '-m', module, '--ros-args', *map(str, ros_args)]
        self._log = open(self.log_path, 'wb')
        self.proc = subprocess.Popen(self.cmd, env=dict(env), cwd=cwd, stdout=self._log,
                                     stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL)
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
        return log_tail(self.log_path, n)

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
                raise AssertionError(f'{self.name}: no {substring!r} x{count} in its log '
                                     f'within {timeout:g} s:\n{self.tail()}')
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
    """Starts node processes with logs under ``log_dir``; ``close()`` stops what still runs.

    ``params`` are the params files every :meth:`start` passes unless told otherwise::

        launcher = Launcher(tmp_path / 'logs', env, params=['config/lecture_2r.yaml'])
        ctl = launcher.start('computed_torque_controller', 'robot_control.nodes.computed_torque_controller',
                             '-p', 'wait_for_subscribers:=1')
        ctl.wait_log('ready')
    """

    def __init__(self, log_dir: Path, env: Mapping[str, str], params: Sequence[Path | str] = (),
                 cwd: Path | None = None) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env, self.params, self.cwd = dict(env), tuple(params), cwd
        self.procs: list[NodeProcess] = []

    def start(self, name: str, module: str, *ros_args: Any,
              params: Sequence[Path | str] | None = None) -> NodeProcess:
        args: list[str] = []
        for p in self.params if params is None else params:
            args += ['--params-file', str(p)]
        args += [str(a) for a in ros_args]
        n = sum(1 for p in self.procs if p.name == name)
        proc = NodeProcess(name, module, args, self.log_dir / f'{name}{"" if n == 0 else f"_{n}"}.log',
                           self.env, self.cwd)
        self.procs.append(proc)
        return proc

    def log_report(self, n: int = 25) -> str:
        """Each started process's state and the last ``n`` lines of its log: what a failed test
        shows (test/stack/conftest.py adds it to the failure's report)."""
        parts = []
        for p in self.procs:
            state = 'running' if p.running() else f'exited {p.proc.returncode}'
            parts.append(f'--- {p.log_path.stem} ({state}; the end of its log) ---\n{p.tail(n)}')
        return '\n'.join(parts)

    def close(self) -> None:
        for p in self.procs:
            if p.running():
                p.stop(signal.SIGINT, timeout=5.0)
            else:
                p.kill()  # reaps and closes the log


# --- the test process's own rclpy node ------------------------------------------------------

class Collector:
    """Subscription callback that keeps (monotonic receive time, message); waits are bounded."""

    def __init__(self, on_message: Callable[[Any], None] | None = None) -> None:
        self.cond = threading.Condition()
        self.items: list[tuple[float, Any]] = []
        #: with ``collect(..., with_info=True)``: each message's rmw info (``source_timestamp``:
        #: when the publisher sent it), in the order of ``items``
        self.infos: list[dict[str, Any]] = []
        self.on_message = on_message
        self.subscription: Any = None  # the rclpy subscription, set by TestNode.collect
        self.last_received = 0.0

    def __call__(self, msg: Any, info: dict[str, Any] | None = None) -> None:
        with self.cond:
            self.items.append((time.monotonic(), msg))
            if info is not None:
                self.infos.append(info)
            self.cond.notify_all()
        self.last_received = time.monotonic()
        if self.on_message is not None:
            self.on_message(msg)

    @property
    def msgs(self) -> list[Any]:
        """The messages so far, in the order received."""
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
        """Wait for at least ``n`` messages; returns all of them."""
        self.wait(lambda m: len(m) >= n, timeout, f'{n} {what}')
        return self.msgs


class TestNode:
    """A node of the test process (spun by its harness's background executor).

    ``collect`` subscribes and keeps what arrives; ``publisher`` is a plain rclpy publisher;
    ``set_parameters`` / ``get_parameters`` call another node's parameter services::

        errors = node.collect(JointState, '/computed_torque_controller/tracking_error', STATE_QOS)
        node.set_parameters('computed_torque_controller', {'controller.natural_frequency': [60.0, 50.0]})
        node.get_parameters('computed_torque_controller', ['controller.law'])   # {'controller.law': ...}
    """

    __test__ = False  # not a pytest class

    def __init__(self, harness: RosHarness, name: str) -> None:
        import rclpy
        self.harness = harness
        self.node = rclpy.create_node(name, context=harness.context)
        self._clients: dict[tuple[str, str], Any] = {}
        self._collectors: list[Collector] = []
        harness.add(self)

    def publisher(self, msg_type: Any, topic: str, qos: Any) -> Any:
        return self.node.create_publisher(msg_type, topic, qos)

    def collect(self, msg_type: Any, topic: str, qos: Any,
                on_message: Callable[[Any], None] | None = None, with_info: bool = False) -> Collector:
        col = Collector(on_message)
        callback = (lambda msg, info: col(msg, info)) if with_info else col
        col.subscription = self.node.create_subscription(msg_type, topic, callback, qos)
        self._collectors.append(col)
        return col

    def drain(self, quiet: float = 0.2, timeout: float = 10.0) -> None:
        """Wait (bounded) until no collector has received anything for ``quiet`` s: once the
        stack has stopped, what its nodes delivered is in this node's readers, and the executor
        thread, starved on a loaded machine, may still be taking it (seen: 277 of 401)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            last = max((c.last_received for c in self._collectors), default=0.0)
            if time.monotonic() - last >= quiet:
                return
            time.sleep(0.02)

    def wait_matched(self, *endpoints: Any, timeout: float = START_TIMEOUT) -> None:
        """Wait until each publisher has a matched subscription and each :class:`Collector` a
        matched publisher, on this side: a volatile reader drops what was sent before that."""
        def matched(e: Any) -> bool:
            if isinstance(e, Collector):
                return e.subscription is not None and e.subscription.get_publisher_count() >= 1
            return bool(e.get_subscription_count() >= 1)
        wait_until(lambda: all(matched(e) for e in endpoints), timeout,
                   'a match for ' + ', '.join(getattr(getattr(e, 'subscription', e), 'topic_name', '?')
                                              for e in endpoints))

    def client(self, srv_type: Any, service: str) -> Any:
        """A client of ``service``, made once and kept with the node (destroying one while the
        executor thread waits on it can kill that thread)."""
        key = (srv_type.__name__, service)
        if key not in self._clients:
            self._clients[key] = self.node.create_client(srv_type, service)
        return self._clients[key]

    def call(self, srv_type: Any, service: str, request: Any, timeout: float = REPLY_TIMEOUT,
             idempotent: bool = False) -> Any:
        """Call a service and return its response. An idempotent request (a read) is sent again
        every 2 s until the timeout: rmw_fastrtps drops a reply whose writer has not yet matched
        this client's reader (a server that has just started, on a loaded machine)."""
        cli = self.client(srv_type, service)
        wait_until(cli.service_is_ready, timeout, f'service {service}', poll=0.01)
        deadline = time.monotonic() + timeout
        while True:
            fut = cli.call_async(request)
            left = deadline - time.monotonic()
            try:
                wait_until(fut.done, min(left, 2.0) if idempotent else left, f'a reply from {service}')
                return fut.result()
            except AssertionError:
                cli.remove_pending_request(fut)
                if not idempotent or time.monotonic() >= deadline:
                    raise

    def set_parameters(self, node_name: str, values: Mapping[str, Any],
                       timeout: float = REPLY_TIMEOUT) -> list[Any]:
        """Set parameters of node ``node_name`` (``rcl_interfaces/SetParameters``, one result
        per value, in order: ``.successful`` and the one-line ``.reason`` of a refusal)."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter
        req = SetParameters.Request(
            parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
        return list(self.call(SetParameters, f'{_node_path(node_name)}/set_parameters', req, timeout).results)

    def get_parameters(self, node_name: str, names: Iterable[str],
                       timeout: float = REPLY_TIMEOUT) -> dict[str, Any]:
        """Parameters of node ``node_name`` as Python values (arrays as lists; None if unset)."""
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python
        names = list(names)
        res = self.call(GetParameters, f'{_node_path(node_name)}/get_parameters',
                        GetParameters.Request(names=names),
                        timeout, idempotent=True)
        out: dict[str, Any] = {}
        for name, value in zip(names, res.values, strict=False):
            v = parameter_value_to_python(value)
            out[name] = v if v is None or isinstance(v, (str, bool, int, float)) else list(v)
        return out

    def lifecycle_state(self, node_name: str, timeout: float = REPLY_TIMEOUT) -> str:
        """A managed node's lifecycle state label (``lifecycle_msgs/GetState``): 'unconfigured',
        'inactive', 'active', 'finalized'."""
        from lifecycle_msgs.srv import GetState
        return str(self.call(GetState, f'{_node_path(node_name)}/get_state', GetState.Request(),
                             timeout, idempotent=True).current_state.label)

    def change_state(self, node_name: str, transition: str, timeout: float = REPLY_TIMEOUT) -> bool:
        """Ask a managed node for a transition by label ('configure', 'activate', 'deactivate',
        'cleanup', 'shutdown'; ``lifecycle_msgs/ChangeState``); True if it succeeded. Without a
        reply within 2 s, the node's state is asked: in the transition's goal state, the reply was
        lost (True); otherwise the request is sent again, within ``timeout``."""
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState

        from robot_control.ros.messages import TRANSITION_GOAL
        req = ChangeState.Request(transition=Transition(label=transition))
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            try:
                return bool(self.call(ChangeState, f'{_node_path(node_name)}/change_state', req,
                                      min(left, 2.0)).success)
            except AssertionError:
                # no reply: lost, or the transition is slow; the state says whether it happened
                if time.monotonic() >= deadline or transition not in TRANSITION_GOAL:
                    raise
                state = self.lifecycle_state(node_name, max(deadline - time.monotonic(), 0.1))
                if state == TRANSITION_GOAL[transition]:
                    return True

    def destroy(self) -> None:
        """Destroy the node and every endpoint of it, never while the executor waits on them."""
        self.harness.remove(self)


def _node_path(node_name: str) -> str:
    return node_name if node_name.startswith('/') else '/' + node_name


class RosHarness:
    """rclpy initialised on ``domain_id`` in a context of its own, spun in a background thread.

    Put the process's environment right first (:func:`process_environment`); ``node()`` makes
    a fresh :class:`TestNode`; ``shutdown()`` ends the context.
    """

    def __init__(self, domain_id: int) -> None:
        ros_env.require_loopback({**os.environ, 'ROS_DOMAIN_ID': str(domain_id)})
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        self.domain_id = domain_id
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.executor = SingleThreadedExecutor(context=self.context)
        self._stop = threading.Event()
        # Held while the executor waits: entities are destroyed between waits, in this order,
        # and never by the garbage collector (a finaliser under a waiting executor can hang in
        # Fast DDS's timer unregistration).
        self._lock = threading.Lock()
        self._nodes: list[TestNode] = []
        self.thread = threading.Thread(target=self._spin, name='ros-test-executor', daemon=True)
        self.thread.start()
        self.count = 0

    def _spin(self) -> None:
        lean = os.environ.get('ROBOT_CONTROL_EXECUTOR', 'lean') != 'rclpy'
        next_round = 0.0
        while not self._stop.is_set() and self.context.ok():
            with self._lock:
                subs = [s for n in self._nodes for s in n.node.subscriptions] if lean else []
                if not subs:
                    self.executor.spin_once(timeout_sec=0.02)
                    continue
                others = self._wait_lean(subs)
                if others or time.monotonic() >= next_round:
                    next_round = time.monotonic() + HARNESS_ROUND_S
                    self.executor.spin_once(timeout_sec=0.0)

    def _wait_lean(self, subs: list[Any]) -> bool:
        """One wait on the subscriptions, clients and services (rclpy's executor costs about
        600 us of CPU a message, the ros layer's Spinner measured it; a stack test receives
        three a step), then every queued message of the ready subscriptions, delivered in
        order. True if a client or service is ready: the executor then answers it."""
        from contextlib import ExitStack

        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

        from robot_control.ros.spin import Spinner
        clients = [c for n in self._nodes for c in n.node.clients]
        services = [s for n in self._nodes for s in n.node.services]
        with ExitStack() as held:   # handles stay valid while waited on
            for ent in (*subs, *clients, *services, self.context):
                held.enter_context(ent.handle)
            ws = _rclpy.WaitSet(len(subs), 0, 0, len(clients), len(services), 0, self.context.handle)
            try:
                for sub in subs:
                    ws.add_subscription(sub.handle)
                for cli in clients:
                    ws.add_client(cli.handle)
                for srv in services:
                    ws.add_service(srv.handle)
                ws.wait(int(0.02 * 1e9))
                ready = set(ws.get_ready_entities('subscription'))
                others = bool(ws.get_ready_entities('client') or ws.get_ready_entities('service'))
            finally:
                ws.destroy_when_not_in_use()
            for sub in subs:
                if sub.handle.pointer in ready:
                    while (taken := sub.handle.take_message(sub.msg_type, sub.raw)) is not None:
                        Spinner.deliver(sub, taken)
        return others

    def add(self, node: TestNode) -> None:
        with self._lock:
            self._nodes.append(node)
            self.executor.add_node(node.node)

    def remove(self, node: TestNode) -> None:
        """Take `node` out of the executor and destroy its clients, subscriptions, publishers
        and services, then the node itself. Idempotent."""
        with self._lock:
            if node not in self._nodes:
                return
            self._nodes.remove(node)
            self.executor.remove_node(node.node)
            for client in list(node._clients.values()):
                node.node.destroy_client(client)
            node._clients.clear()
            node.node.destroy_node()

    def node(self, prefix: str = 'stack_test') -> TestNode:
        """A new test node, named ``<prefix>_<pid>_<n>`` (unique on the domain)."""
        self.count += 1
        return TestNode(self, f'{prefix}_{os.getpid()}_{self.count}')

    def shutdown(self) -> None:
        """Stop the executor's thread, destroy every node made here, then the executor and the
        context. Idempotent."""
        self._stop.set()
        self.thread.join(5.0)
        for node in list(self._nodes):
            self.remove(node)
        self.executor.shutdown()
        self.context.try_shutdown()


# --- the stack ------------------------------------------------------------------------------

def _fit_waits(overrides: dict[str, Any], nodes: Sequence[str], lockstep: bool, test_ready: str) -> None:
    """The runner's start barrier, counted for the nodes started and for the test node's own
    subscriptions (states, commands, tracking errors), on both sides of each match: the plant
    and the controller wait until their writers have matched the test node's readers, and the
    plant waits for the test node's ``~/ready`` (its readers have matched them). A volatile
    reader drops what was published before *its* side matched, so without both the test node
    could miss the first states."""
    def n(*names: str) -> int:
        return sum(1 for x in names if x in nodes)

    def p(name: str) -> dict[str, Any]:
        return overrides[f'/**/{name}']['ros__parameters']

    p(_PLANT)['wait_for_subscribers'] = n(_CONTROLLER, _TRAJECTORY, _RECORDER) + 1  # joint_states readers
    # /clock: the time source of every sim-time node, and the recorder's own subscription
    p(_PLANT)['wait_for_clock_subscribers'] = (
        n(_CONTROLLER, _TRAJECTORY, _RECORDER) + n(_RECORDER) if lockstep else 0)
    p(_PLANT)['wait_for_ready'] = (
        [f'/{x}/ready' for x in STACK_NODES if x != _PLANT and x in nodes] + [test_ready])
    p(_CONTROLLER)['wait_for_subscribers'] = n(_PLANT, _RECORDER) + 1            # command readers
    p(_CONTROLLER)['wait_for_tracking_subscribers'] = n(_RECORDER) + 1
    p(_TRAJECTORY)['wait_for_setpoint_subscribers'] = n(_CONTROLLER, _RECORDER)


class Stack:
    """The stack's nodes as processes on a private loopback domain, and a test node to talk to them.

    ``config``, ``case``, ``law``, ``mode`` (``'lockstep'`` or ``'realtime'``), ``mass_error``,
    ``com_error``, ``command_timeout``, ``rate_hz`` and ``realtime_priority`` mean what they mean
    to ``robot-control run`` (:class:`robot_control.launch.runner.RunOptions`). Also:

    * ``nodes``: which of :data:`STACK_NODES` to start (default all four); the start barrier
      counts only those, and your test node plays the rest (create its publishers with
      ``hold=True``, before ``release()``).
    * ``bag``: the recorder's bag directory (must not exist); default: in the work directory,
      deleted at ``close()``. ``work_dir``: node logs and stats (default: a temporary
      directory, deleted at ``close()``).
    * ``params``: more parameter overrides, ``{node name or '/**': {nested params}}``, e.g.
      ``{'sim_plant': {'plant': {'damping': [0.1, 0.1]}}}``; checked by the nodes' schema.
    * ``duration``: the plant's run length in s (default: the case's; 0: until stopped).
    * ``hold``: start the nodes but keep the plant waiting until :meth:`release`.
    * ``harness``: an existing :class:`RosHarness` (its domain and context) instead of a new
      domain and context of the stack's own. Without one, :meth:`start` puts the loopback DDS
      settings into this process's ``os.environ`` (:func:`process_environment`, before its
      ``rclpy.init``); a ``ROS_DOMAIN_ID`` already set is left alone.

    ``with Stack(...) as stack`` calls :meth:`start` and, however the block ends, :meth:`close`.
    While it runs: ``stack.node`` (:class:`TestNode`), ``stack.states`` / ``stack.commands`` /
    ``stack.errors`` (:class:`Collector` of ``joint_states``, ``effort_controller/commands`` (servo
    laws: ``position_controller/commands``),
    the controller's ``~/tracking_error``, from the first step on), ``stack.domain_id``.
    After :meth:`stop` (which :meth:`wait_done` calls): ``stack.exit_codes``, ``stack.stats``
    (each node's stats file), ``stack.bag_note`` and :meth:`tracking` / :meth:`run_data`.
    """

    def __init__(self, config: str | Path, *, case: str | None = None, law: str | None = None,
                 mode: str = 'lockstep', bag: str | Path | None = None, nodes: Iterable[str] = STACK_NODES,
                 mass_error: float | None = None, com_error: float | None = None,
                 command_timeout: float | None = None, rate_hz: float | None = None,
                 realtime_priority: int | None = None, duration: float | None = None,
                 params: Mapping[str, Mapping[str, Any]] | None = None, hold: bool = False,
                 work_dir: str | Path | None = None, harness: RosHarness | None = None,
                 start_timeout: float = START_TIMEOUT) -> None:
        if mode not in ('lockstep', 'realtime'):
            raise ConfigError(f'mode: expected lockstep or realtime, got {mode!r}')
        self.nodes = [n for n in STACK_NODES if n in set(nodes)]  # the runner's start order
        unknown = sorted(set(nodes) - set(STACK_NODES))
        if unknown or not self.nodes:
            raise ConfigError(f'nodes: expected some of {list(STACK_NODES)}, got {sorted(set(nodes))}')
        self.options = runner.RunOptions(config=Path(config), law=law, case=case, mode=mode,
                                         bag=Path(bag) if bag is not None else None, mass_error=mass_error,
                                         com_error=com_error, command_timeout=command_timeout,
                                         rate_hz=rate_hz,
                                         realtime_priority=realtime_priority)
        self.duration, self.extra_params = duration, dict(params or {})
        self.hold, self.start_timeout = hold, start_timeout
        self._work_arg, self._harness_arg = work_dir, harness
        self.work_dir: Path | None = None
        self.bag: Path | None = None
        self.domain_id: int | None = None
        self.harness: RosHarness | None = None
        self.node: TestNode = None  # type: ignore[assignment]  # set by start()
        self.states = self.commands = self.errors = Collector()
        self.procs: dict[str, runner.Process] = {}
        self.extra: list[str] = []   # controllers started by add_controller
        self._env: dict[str, str] = {}
        self._goal_pub: Any = None                  # made at the first send_goal
        self._goal_events: Collector | None = None
        self.logs: dict[str, Path] = {}
        self.exit_codes: dict[str, int] = {}
        self.stats: dict[str, Any] = {}
        self.bag_note = ''
        self._bag_lock: Any = None
        self._overrides: dict[str, Any] = {}
        self._model: Any = None
        self._ready_pub: Any = None
        self._released = self._stopped = self._closed = False
        self._own_domain = self._own_work = False

    # -- life cycle --------------------------------------------------------------------------

    def __enter__(self) -> Stack:
        try:
            self.start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, exc_type: Any, *exc: Any) -> None:
        if exc_type is None:
            self.close()
            return
        # a failed test: every node's log tail and stats on stderr (pytest shows them with the
        # failure), read after stopping, so that each ends with its summary
        keep, self._own_work = self._own_work, False
        try:
            self.close()
            self._report_failure()
        finally:
            if keep and self.work_dir is not None:
                shutil.rmtree(self.work_dir, ignore_errors=True)

    def _report_failure(self) -> None:
        report_logs(self.logs)
        for name, stats in self.stats.items():
            print(f'--- {name} stats: {json.dumps(stats, sort_keys=True)[:2000]}', file=sys.stderr)

    def start(self) -> Stack:
        """Check the configuration (as the runner does, before any process), start the nodes
        and, unless ``hold``, release the plant and wait until the stack is ready."""
        # as given, or a bare name from the package's config/ (docs/testing.md)
        config = resolve_params_file(self.options.config)
        self.options = opts = dataclasses.replace(self.options, config=config)
        self._params_file: ParamsFile = read_checked(opts.config)   # read and checked once, as the runner
        params = self._params_file.params
        duration = case_duration(params, opts.case) if self.duration is None else float(self.duration)
        self._own_work = self._work_arg is None
        self.work_dir = (Path(tempfile.mkdtemp(prefix='robot_control_stack_')) if self._own_work
                         else Path(self._work_arg))
        self.work_dir.mkdir(parents=True, exist_ok=True)
        self.bag = (Path(opts.bag) if opts.bag is not None else self.work_dir / 'bag').resolve()
        if _RECORDER in self.nodes:   # locked until close: a second Stack or run on it is refused
            self._bag_lock = runner.lock_bag_dir(self.bag, 'bag')
        if self._harness_arg is not None:
            self.harness, self.domain_id = self._harness_arg, self._harness_arg.domain_id
            env = ros_env.ros_environment(self.domain_id)
        else:
            self.domain_id = ros_env.allocate_domain_id()
            self._own_domain = True
            env = process_environment(self.domain_id, set_domain=False)
            # the nodes' fork server first: its imports overlap the harness's and the test node's set-up
            if forkserver.enabled(env):
                forkserver.server_for(env, list(NODES.values()))
            self.harness = RosHarness(self.domain_id)
        self._env = env
        self.node = self.harness.node('stack_test')
        self._subscribe()
        self._overrides = self._make_overrides(duration)
        path = self.work_dir / 'overrides.yaml'
        path.write_text(yaml.safe_dump(self._overrides))
        check_params_file(path, 'the stack\'s overrides')
        for name in self.nodes:
            self.logs[name] = self.work_dir / f'{name}.log'
            self.procs[name] = runner.start_node(name, opts, path, self.logs[name], env)
        if self.hold:
            self.wait_ready()  # every node up; the plant waits for release()
        else:
            self.release()
        return self

    def _subscribe(self) -> None:
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray, String

        from robot_control.ros.names import READY_QOS, STATE_TOPIC, TRACKING_ERROR_TOPIC
        self.states = self.node.collect(JointState, STATE_TOPIC, collect_qos())
        # efforts, or a servo run's position references (position_controller/commands)
        topic = '/' + runner.command_topic(self.options, self._params_file.params)
        self.commands = self.node.collect(Float64MultiArray, topic, collect_qos())
        self.errors = self.node.collect(JointState, TRACKING_ERROR_TOPIC, collect_qos())
        self._ready_pub = self.node.node.create_publisher(String, '~/ready', READY_QOS)

    def _make_overrides(self, duration: float) -> dict[str, Any]:
        assert self.work_dir is not None and self.bag is not None
        ov = runner.stack_overrides(self.options, duration, self.work_dir, self.bag,
                                    self._params_file.params)
        _fit_waits(ov, self.nodes, self.options.mode == 'lockstep',
                   f'{self.node.node.get_fully_qualified_name()}/ready')
        for key, value in self.extra_params.items():
            target = key if key.startswith('/') else f'/**/{key}'  # '/**', '/**/name' as given
            merge_params(ov.setdefault(target, {}).setdefault('ros__parameters', {}), value)
        return ov

    @property
    def env(self) -> dict[str, str]:
        """The environment the stack's processes run in (its domain, loopback discovery, the
        profile): for a tool you start beside it, e.g. ``robot-control topic list``."""
        return dict(self._env)

    def release(self) -> None:
        """Let the plant take its first step: the test node says it is ready once its
        subscriptions have matched the started nodes' publishers; then wait until ready."""
        if not self._released:
            # every node up first (its clients made): nothing is created while the plant steps
            self.wait_ready()
            subs = ([self.states] if _PLANT in self.nodes else []) + (
                [self.commands, self.errors] if _CONTROLLER in self.nodes else [])
            self._wait(lambda: all(c.subscription.get_publisher_count() >= 1 for c in subs),
                       self.start_timeout,
                       'the test node\'s subscriptions to match the stack\'s publishers')
            from std_msgs.msg import String
            self._ready_pub.publish(String(data='test node'))
            self._released = True
        self.wait_ready()

    def wait_ready(self, timeout: float | None = None) -> None:
        """Wait until every started node serves its parameters and, once released, the plant
        has published its first state; a node that exits meanwhile fails the wait."""
        timeout = self.start_timeout if timeout is None else timeout
        from rcl_interfaces.srv import GetParameters
        for name in self.nodes:
            cli = self.node.client(GetParameters, f'/{name}/get_parameters')
            # (rclpy's wait_for_service sleeps in steps of 0.25 s: polled here every 20 ms)
            self._wait(cli.service_is_ready, timeout, f'{name} to serve parameters')
        if _PLANT in self.nodes and self._released:
            self._wait(lambda: len(self.states) > 0 or self.procs[_PLANT].poll() is not None, timeout,
                       'the first state')

    def add_controller(self, name: str, law: str | None = None, *, autostart: bool = False,
                       params: Mapping[str, Any] | None = None) -> runner.Process:
        """Start one more controller process on the stack's domain, as node ``name`` (``-r
        __node:=name``): the params file and the stack's common overrides, ``law`` (default: the
        stack's), inactive unless ``autostart`` (lifecycle: activate it with
        ``stack.node.change_state(name, 'activate')``), the stack controller's real-time scheduling,
        ``params`` nested overrides of its own.
        It publishes on the same command topic as the stack's controller, only while active. It
        is stopped after the stack's nodes; its stats are ``stats[name]`` after :meth:`stop`."""
        if self.work_dir is None or self.domain_id is None:
            raise StackError('add_controller: start the stack first')
        if name in self.procs:
            raise ConfigError(f'add_controller: a node named {name} is already running')
        ctl = self._overrides.get(f'/**/{_CONTROLLER}', {}).get('ros__parameters', {})
        own: dict[str, Any] = {'autostart': bool(autostart),
                               'stats_file': str(self.work_dir / f'{name}.json')}
        # scheduled as the stack's controller (the runner's SCHED_FIFO in realtime): a loop node too
        own.update({k: v for k, v in ctl.items() if k.startswith('realtime_')})
        if law:
            own['controller'] = {'law': law}
        merge_params(own, dict(params or {}))
        path = self.work_dir / f'{name}.yaml'
        path.write_text(yaml.safe_dump({f'/**/{name}': {'ros__parameters': own}}))
        cmd = runner.node_command(_CONTROLLER, self.options, self.work_dir / 'overrides.yaml')
        cmd += ['--params-file', str(path), '-r', f'__node:={name}']
        self.logs[name] = self.work_dir / f'{name}.log'
        proc = runner.spawn_node(cmd, self.logs[name], self._env)
        self.procs[name] = proc
        self.extra.append(name)
        from rcl_interfaces.srv import GetParameters
        cli = self.node.client(GetParameters, f'/{name}/get_parameters')
        self._wait(cli.service_is_ready, self.start_timeout,
                   f'{name} to serve parameters')
        return proc

    def wait_done(self, timeout: float | None = None) -> dict[str, int]:
        """Wait for the plant to finish the case, then stop the stack (:meth:`stop`); returns
        the exit codes. Fails (:class:`StackError`) when a node died or failed, or the bag
        was not finalised. ``timeout`` defaults to the runner's bound."""
        if _PLANT not in self.nodes or not self._released:
            raise StackError('wait_done: no plant is running (not started, or held: call release())')
        if timeout is None:
            d = float(self._overrides['/**/sim_plant']['ros__parameters']['plant']['duration'])
            timeout = 120.0 + d * (20.0 if self.options.mode == 'lockstep' else 2.0)
        plant = self.procs[_PLANT]
        self._wait(lambda: plant.poll() is not None, timeout, 'sim_plant to finish the case')
        if plant.returncode != 0:
            raise StackError(self._died(_PLANT))
        # the recorder finishes once it holds what the others published (the runner's ending)
        codes = self.stop()
        bad = {n: c for n, c in codes.items() if c not in runner.CLEAN_EXITS}
        if bad:
            raise StackError(f'nodes exited with errors {bad}:\n' + '\n'.join(self._died(n) for n in bad))
        if _RECORDER in self.nodes and 'finalised with' not in self.bag_note:
            raise StackError(self.bag_note)
        return codes

    def stop(self) -> dict[str, int]:
        """Stop every node with the runner's ending (:func:`robot_control.launch.runner.stop_nodes`: the
        plant first, the recorder last, SIGINT then SIGTERM then SIGKILL), check the bag (repaired
        if the recorder could not finish it: ``bag_note`` says which) and read the node stats.
        Idempotent; returns the exit codes. The controllers added by :meth:`add_controller` stop
        with the helpers, before the recorder."""
        if self._stopped:
            return self.exit_codes
        self._stopped = True
        extra: dict[str, int] = {}

        def before_recorder() -> None:
            for name in self.extra:
                extra[name] = runner.stop_node(self.procs[name])
            if self.work_dir is not None:
                runner.expect_recorded(self.work_dir, self.options.mode, '',
                                       '/' + runner.command_topic(self.options, self._params_file.params))
        self.exit_codes = runner.stop_nodes(self.procs, before_recorder)
        for name in self.extra:   # the hook does not run without a live recorder
            if name not in extra:
                extra[name] = runner.stop_node(self.procs[name])
        self.exit_codes.update(extra)
        if self.node is not None:  # the collectors hold all that was delivered, tail included
            self.node.drain()
        if _RECORDER in self.nodes and self.bag is not None:
            self.bag_note = runner.bag_state(self.bag)
        for name in self.nodes + self.extra:
            if self.work_dir is None:  # start() failed before any process: nothing to read
                break
            try:
                self.stats[name] = json.loads((self.work_dir / f'{name}.json').read_text())
            except (OSError, ValueError):
                pass  # killed before it wrote one
        return self.exit_codes

    def close(self) -> None:
        """Stop, destroy the test node, shut its context down, release the domain and delete
        the temporary work directory (with a default bag). Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self.stop()
        finally:
            for p in self.procs.values():  # only if stopping itself was cut short
                if p.poll() is None:
                    p.kill()
                    p.wait()
            if self.node is not None:
                self.node.destroy()
            if self._own_domain and self.harness is not None:
                self.harness.shutdown()
            if self._own_domain and self.domain_id is not None:
                ros_env.release_domain_id(self.domain_id)
            if self._bag_lock is not None:
                self._bag_lock.release()
            if self._own_work and self.work_dir is not None:
                shutil.rmtree(self.work_dir, ignore_errors=True)

    # -- results -----------------------------------------------------------------------------

    @property
    def model(self) -> Any:
        """The plant's (true) :class:`robot_control.core.model.RobotModel`, from the params file and
        the overrides; ``stack.model.joint_names`` is the joint order of every message."""
        if self._model is None:
            self._model = build_model(self._plant_params())
        return self._model

    def run_data(self) -> Any:
        """The run from the finalised bag (:func:`robot_control.results.analysis.load_run`, tip positions
        from the plant's model); after :meth:`stop`."""
        from robot_control.results.analysis import load_run
        if not self._stopped or _RECORDER not in self.nodes:
            raise StackError('run_data: needs a stopped stack with a recorder (call wait_done() or stop())')
        return load_run(self.bag, self.model)  # type: ignore[arg-type]

    # -- trajectory goals -------------------------------------------------------------------
    def send_goal(self, joint_names: Sequence[str], points: Sequence[Any], start_ns: int = 0,
                  timeout: float = REPLY_TIMEOUT) -> int:
        """Send a goal to the trajectory publisher's ``~/joint_trajectory`` as ``ros2 topic pub``
        would (reliable, volatile) and return its goal id once the publisher has answered it
        (accepted or rejected: :meth:`goal_events`). ``points``: (time_from_start s, positions,
        velocities or None, accelerations or None) in ``joint_names`` order; ``start_ns`` 0
        starts it at the newest state (JTC's stamp 0), else at that stamp. In lockstep, where
        the plant runs as fast as it can, stamp it ahead of the newest state you saw."""
        from trajectory_msgs.msg import JointTrajectory

        from robot_control.ros.names import GOAL_QOS
        if _TRAJECTORY not in self.nodes:
            raise StackError('send_goal: the stack has no trajectory publisher')
        events = self._goal_status()
        if self._goal_pub is None:
            self._goal_pub = self.node.publisher(JointTrajectory, f'{_TRAJECTORY}/joint_trajectory', GOAL_QOS)
        self._wait(lambda: self._goal_pub.get_subscription_count() >= 1, timeout, 'the goal subscription')
        before = max((g for g, _, _ in self.goal_events()), default=0)
        self._goal_pub.publish(goal_msg(joint_names, points, start_ns))
        found = events.wait(lambda _: next((g for g, st, _ in self.goal_events() if g > before
                                            and st in ('accepted', 'rejected')), None), timeout,
                            'the goal\'s answer')
        return int(found)

    def goal_events(self) -> list[tuple[int, str, Any]]:
        """Every goal event on ``~/goal_status`` so far: (goal id, state, the DiagnosticStatus);
        states: accepted, rejected, preempted, succeeded, failed, aborted."""
        from robot_control.ros.messages import goal_event
        return [(*ev, st) for st in self._goal_status().msgs if (ev := goal_event(st)) is not None]

    def wait_goal(self, goal: int, timeout: float | None = None) -> tuple[str, Any]:
        """Wait for the end of goal ``goal``: (its final state, the DiagnosticStatus saying it)."""
        timeout = self.start_timeout * 4 if timeout is None else timeout
        return self._goal_status().wait(
            lambda _: next(((st, m) for g, st, m in self.goal_events() if g == goal and st != 'accepted'),
                           None),
            timeout, f'the end of goal {goal}')

    def _goal_status(self) -> Collector:
        from diagnostic_msgs.msg import DiagnosticStatus

        from robot_control.ros.names import GOAL_STATUS_QOS
        if self._goal_events is None:
            self._goal_events = self.node.collect(DiagnosticStatus, f'{_TRAJECTORY}/goal_status',
                                                  GOAL_STATUS_QOS)
        return self._goal_events

    def tracking(self, source: str = 'bag') -> dict[str, Any]:
        """Tracking over the run: ``max_joint_error`` (rad, max |e| over every joint and step),
        ``max_joint_error_per_joint`` and ``steps``.

        ``source='bag'`` (after :meth:`stop`): :func:`robot_control.results.analysis.tracking_summary`
        of the bag, with RMS, peak torque and, for a planar arm, ``max_tip_error`` (m).
        ``source='topic'`` (any time): from the ``~/tracking_error`` messages received so far
        (position = e).
        """
        if source == 'bag':
            from robot_control.results.analysis import tracking_summary
            return tracking_summary(self.run_data())
        if source != 'topic':
            raise ValueError(f"source: expected 'bag' or 'topic', got {source!r}")
        e = np.array([m.position for m in self.errors.msgs], dtype=float)
        if e.size == 0:
            raise StackError('tracking: no tracking_error message received')
        return {'steps': len(e), 'max_joint_error': float(np.max(np.abs(e))),
                'max_joint_error_per_joint': np.max(np.abs(e), axis=0).tolist()}

    def log(self, name: str) -> str:
        """The output of node ``name`` so far."""
        return self.logs[name].read_text(errors='replace')

    def _plant_params(self) -> dict[str, Any]:
        """The plant's parameters: the params file, then the overrides (its true model)."""
        params = self._params_file.for_node(_PLANT)
        for key in ('/**', f'/**/{_PLANT}'):
            merge_params(params, self._overrides.get(key, {}).get('ros__parameters', {}))
        return params

    def _died(self, name: str) -> str:
        p = self.procs[name]
        return f'{name} {runner.how_it_ended(int(p.returncode))}:\n{log_tail(self.logs[name])}'

    def _wait(self, pred: Callable[[], Any], timeout: float, what: str) -> Any:
        """wait_until, failing at once (with the log) when a node other than a finished plant exits."""
        def check() -> Any:
            value = pred()
            if value:
                return value
            for name, p in self.procs.items():
                if p.poll() is not None and not (name == _PLANT and p.returncode == 0):
                    raise StackError(f'while waiting for {what}: ' + self._died(name))
            return value
        try:
            return wait_until(check, timeout, what, poll=0.02)
        except StackError:
            raise
        except AssertionError as exc:
            raise StackError(str(exc)) from None


def goal_msg(joint_names: Sequence[str], points: Sequence[Any], start_ns: int = 0) -> Any:
    """A trajectory_msgs/JointTrajectory goal: ``points`` as (time_from_start s, positions,
    velocities or None, accelerations or None), in ``joint_names`` order."""
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from robot_control.ros.messages import ns_stamp, seconds_duration
    msg = JointTrajectory()
    msg.header.stamp = ns_stamp(int(start_ns))
    msg.joint_names = [str(n) for n in joint_names]
    for t, q, qd, qdd in points:
        pt = JointTrajectoryPoint()
        pt.positions = [float(x) for x in q]
        if qd is not None:
            pt.velocities = [float(x) for x in qd]
        if qdd is not None:
            pt.accelerations = [float(x) for x in qdd]
        pt.time_from_start = seconds_duration(t)
        msg.points.append(pt)
    return msg


#: The test node's history per topic: 100 s at 200 Hz. Its executor is a Python thread beside
#: your test, which a busy machine starves while a lockstep plant runs on: with 1000, L45 lost a
#: 4 s window (800 tracking errors) of a 30 s run. DDS holds them until taken (3 MB for three).
COLLECT_DEPTH = 20000


def collect_qos() -> Any:
    """Reliable and volatile, as the stack's readers, with room for a long lag (COLLECT_DEPTH)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=COLLECT_DEPTH,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


# --- pytest fixture form --------------------------------------------------------------------

def _ros_stack(tmp_path: Path) -> Iterator[Callable[..., Stack]]:
    """Factory fixture: ``ros_stack(config, **Stack options)`` returns a started :class:`Stack`
    (its work directory under ``tmp_path``); every stack is closed at teardown."""
    stacks: list[Stack] = []

    def make(config: str | Path, **kwargs: Any) -> Stack:
        kwargs.setdefault('work_dir', tmp_path / f'stack{len(stacks)}')
        stack = Stack(config, **kwargs)
        stacks.append(stack)
        return stack.start()

    try:
        yield make
    finally:
        for s in reversed(stacks):
            s.close()


try:
    import pytest
except ImportError:  # the module works without pytest; only the fixture needs it
    pass
else:
    ros_stack = pytest.fixture(name='ros_stack')(_ros_stack)
    __all__.append('ros_stack')

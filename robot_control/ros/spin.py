"""How a node runs: rclpy init on loopback, the lean Spinner, the start barrier, stats, exit codes."""

from __future__ import annotations

import gc
import json
import os
import signal
import sys
import time
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from robot_control.core.stats import StreamingStats, percentile_summary
from robot_control.core.validation import ConfigError, ModelError, capped
from robot_control.ros.env import IN_FLIGHT, require_loopback, use_profile_by_default
from robot_control.ros.names import READY_QOS
from robot_control.ros.realtime import realtime_scheduling


def write_stats(path: str, stats: dict[str, Any]) -> None:
    """Write a node's counters as JSON, with its CPU time (user + system) so far."""
    stats = dict(stats, cpu_s=time.process_time())
    if path:
        tmp = Path(path).with_suffix('.tmp')
        tmp.write_text(json.dumps(stats, indent=1, default=float))
        tmp.replace(path)


def publish_counted(pub: Any, msg: Any, counts: dict[str, int], key: str) -> None:
    """Publish msg and count it in counts[key], with counts[key + IN_FLIGHT] set meanwhile.

    A Ctrl-C raises KeyboardInterrupt at the next bytecode that checks for it, which may
    fall after rclpy's C publish and before the count. The flag is set before the publish
    and cleared with no check point after the count, so a count that a stop signal left at 1
    says the last message may or may not have gone out: the bag's count is n or n + 1.
    """
    flag = key + IN_FLIGHT
    counts[flag] = 1
    pub.publish(msg)
    counts[key] += 1
    counts[flag] = 0


def percentiles(samples: StreamingStats | Sequence[float]) -> dict[str, float]:
    """p50/p99/max plus the sample count, for node stats ({} with no sample).

    A StreamingStats (what the nodes keep: bounded memory) gives its summary, with the
    mean as well and percentiles within its stated error; a sequence is summarised exactly.
    """
    if isinstance(samples, StreamingStats):
        return samples.summary()
    if not samples:
        return {}
    return dict(percentile_summary(samples), n=len(samples))


def make_node(name: str, node_class: type[Node] = Node) -> Node:
    return node_class(name, automatically_declare_parameters_from_overrides=True)


class Spinner:
    """spin_once() for the hot path: one wait set, built once, on the node's subscriptions.

    rclpy's executor rebuilds its wait set from every entity (parameter services, timers,
    guard conditions) on each spin_once; measured here at about 600 us of CPU per message,
    which on two cores decides whether four Python nodes keep up at 200 Hz. This waits on
    the subscriptions only and calls their callbacks directly; every `housekeeping` seconds
    it lets the executor serve the rest (parameter services, timers). Subscriptions must
    exist before the Spinner is made. ROBOT_CONTROL_EXECUTOR=rclpy uses the executor alone.
    """

    def __init__(self, node: Node, executor: SingleThreadedExecutor, housekeeping: float = 0.1) -> None:
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        self.executor, self.context = executor, node.context
        self.plain = os.environ.get('ROBOT_CONTROL_EXECUTOR', 'lean') == 'rclpy'
        self.subs = list(node.subscriptions)
        # services too (parameters, type description): a request wakes the wait at once and the
        # executor serves it, instead of waiting for the next housekeeping round (measured before:
        # p50 157 ms for a parameter request while running)
        self.services = list(node.services)
        self._stack = ExitStack()
        for ent in self.subs + self.services:  # hold the handles: they stay valid while we wait on them
            self._stack.enter_context(ent.handle)
        self._stack.enter_context(self.context.handle)
        self._wait_set = _rclpy.WaitSet(len(self.subs), 0, 0, 0, len(self.services), 0, self.context.handle)
        self._service_wait_set = _rclpy.WaitSet(0, 0, 0, 0, len(self.services), 0, self.context.handle)
        self._housekeeping, self._next = housekeeping, 0.0

    def add_subscription(self, sub: Any) -> None:
        """Wait on a subscription made after the Spinner too (the recorder's discovered topics)."""
        self._stack.enter_context(sub.handle)
        self.subs.append(sub)
        old = self._wait_set
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        self._wait_set = _rclpy.WaitSet(len(self.subs), 0, 0, 0, len(self.services), 0, self.context.handle)
        old.destroy_when_not_in_use()

    def spin_once(self, timeout_sec: float = 0.1) -> None:
        """Wait up to timeout_sec, then take one message from each ready subscription."""
        if self.plain or not self.subs:  # rcl refuses to wait on an empty wait set
            self.executor.spin_once(timeout_sec=timeout_sec)
            return
        ready = self._wait(timeout_sec)
        if not ready:
            return
        for sub in self.subs:
            if sub.handle.pointer in ready:
                taken = sub.handle.take_message(sub.msg_type, sub.raw)
                if taken is not None:
                    self.deliver(sub, taken)

    def spin_all(self, timeout_sec: float = 0.1) -> None:
        """As spin_once, but take every queued message of each ready subscription: under a
        flood, one wake-up (wait set and all) per message would be most of the cost."""
        if self.plain or not self.subs:
            self.executor.spin_once(timeout_sec=timeout_sec)
            return
        ready = self._wait(timeout_sec)
        for sub in self.subs:
            if sub.handle.pointer in ready:
                self.take_all(sub)

    def drain(self, timeout_sec: float = 0.1) -> int:
        """Wait up to timeout_sec for a message, then take every queued message of every
        subscription, in subscription order; returns how many. For nodes off the control
        loop (recorder, setpoint stream): one wake-up serves a whole batch."""
        if self.plain or not self.subs:  # as in spin_once
            self.executor.spin_once(timeout_sec=timeout_sec)
        else:
            self._wait(timeout_sec)
        return self.take_queued()

    def sleep(self, seconds: float) -> None:
        """Sleep `seconds` of wall time, answering service requests as they come. The nodes off
        the loop batch their messages by sleeping between drains; a parameter request should not
        wait out the sleep (measured: p50 10 ms, p99 25 ms with a 10 ms poll, against 5.7 / 16
        for a bare rclpy node in the same run)."""
        if self.plain or not self.services:
            time.sleep(seconds)
            return
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            self._wait(left, services_only=True)

    def take_queued(self) -> int:
        """Take every queued message now (also after shutdown: what had arrived is kept)."""
        return sum(self.take_all(sub) for sub in self.subs)

    def take_all(self, sub: Any) -> int:
        """Take every queued message of one subscription now; returns how many."""
        n = 0
        while (taken := sub.handle.take_message(sub.msg_type, sub.raw)) is not None:
            self.deliver(sub, taken)
            n += 1
        return n

    def _wait(self, timeout_sec: float, services_only: bool = False) -> list[int]:
        """Wait on the subscriptions and services (or the services alone, without housekeeping),
        answer the requests that came; the ready subscriptions' handles."""
        try:
            now = time.monotonic()
            if not services_only and now >= self._next:
                self._next = now + self._housekeeping
                self.executor.spin_once(timeout_sec=0.0)
            ws = self._service_wait_set if services_only else self._wait_set
            ws.clear_entities()
            for sub in () if services_only else self.subs:
                ws.add_subscription(sub.handle)
            for srv in self.services:
                ws.add_service(srv.handle)
            ws.wait(int(max(timeout_sec, 0.0) * 1e9))
            ready_services = ws.get_ready_entities('service')
            if ready_services:
                self._serve([srv for srv in self.services if srv.handle.pointer in ready_services])
        except RCLError:
            # SIGINT/SIGTERM shut the context down between our check and rcl's (seen: the
            # executor's wait set "context is not valid"): that is a shutdown, not an error
            if self.context.ok():
                raise
            raise ExternalShutdownException() from None
        if not self.context.ok():
            raise ExternalShutdownException()
        return [] if services_only else ws.get_ready_entities('subscription')

    @staticmethod
    def _serve(services: list[Any]) -> None:
        """Answer every queued request of these services now, as rclpy's executor does
        (take, call, send), without its per-round wait set over every entity."""
        for srv in services:
            while True:
                request, header = srv.handle.service_take_request(srv.srv_type.Request)
                if header is None:
                    break
                srv.send_response(srv.callback(request, srv.srv_type.Response()), header)

    @staticmethod
    def deliver(sub: Any, taken: tuple[Any, Any]) -> None:
        """Call a subscription's callback with a message taken from it (and its info, if asked)."""
        if sub._callback_type is sub.CallbackType.MessageOnly:
            sub.callback(taken[0])
        else:
            sub.callback(taken[0], taken[1])

    def close(self) -> None:
        # our wait sets are finalised now, while the context and the entities they were given are
        # still valid, not by the garbage collector at interpreter exit after rclpy's shutdown
        for ws in (self._wait_set, self._service_wait_set):
            ws.destroy_when_not_in_use()
        self._stack.close()


def run(name: str, factory: Callable[[Node], Any], args: Sequence[str] | None = None,
        node_class: type[Node] = Node) -> int:
    """Init rclpy on loopback, build the node's adapter, spin, and clean up.

    Invalid parameters end the process with exit code 2 and one line naming the parameter.
    SIGINT and SIGTERM shut down cleanly (the adapter's `close()` runs). A SIGINT that comes
    before rclpy's handler is installed (start-up) ends the process with 130, no traceback.
    """
    stage = ['start-up']
    try:
        return _run(name, factory, args, stage, node_class)
    except KeyboardInterrupt:
        rclpy.try_shutdown()
        print(f'[INFO] [{name}]: interrupted during {stage[0]}', file=sys.stderr)
        return 130


def _run(name: str, factory: Callable[[Node], Any], args: Sequence[str] | None, stage: list[str],
         node_class: type[Node] = Node) -> int:
    try:
        require_loopback()
    except RuntimeError as exc:
        print(f'[FATAL] [{name}]: {exc}', file=sys.stderr)
        return 2
    use_profile_by_default()
    try:
        rclpy.init(args=list(sys.argv if args is None else args))
        node = make_node(name, node_class)  # a LifecycleNode for the controller
    except RCLError as exc:  # e.g. a params file rcl cannot parse
        print(f'[FATAL] [{name}]: invalid parameter or arguments: {capped(str(exc).splitlines()[0])}',
              file=sys.stderr)
        return 2
    try:
        adapter = factory(node)
        realtime_scheduling(node)  # after the adapter: every DDS thread exists by now
    except (ConfigError, ModelError) as exc:
        node.get_logger().fatal(f'invalid parameter: {exc}')
        node.destroy_node()
        rclpy.try_shutdown()
        return 2
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = Spinner(node, executor)
    # A full collection walks every object of rclpy, numpy and Pinocchio: 18 ms measured, more
    # than three 200 Hz periods. Freezing what start-up made leaves the loop's collections
    # only the loop's own objects (about 1 us measured).
    gc.collect()
    gc.freeze()
    stage[0] = 'shut-down'  # a KeyboardInterrupt can only come once rclpy's handler is gone
    code = 0
    profile_dir = os.environ.get('ROBOT_CONTROL_PROFILE', '')
    profiler = None
    if profile_dir:  # a developer's aid: cProfile of the spin loop, <dir>/<node>.prof
        import cProfile
        profiler = cProfile.Profile()
        profiler.enable()
    try:
        loop = getattr(adapter, 'spin', None)
        if loop is not None:
            code = int(loop(spinner) or 0)
        else:
            while True:
                spinner.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (RCLError, RuntimeError, TypeError):
        # else: an rcl call raced the signal handler's shutdown (RCLError from a wait set,
        # pybind's "Unable to convert call argument" from a take, its TypeError "Unable to
        # convert function return value" from a deserialisation the KeyboardInterrupt hit):
        # a clean Ctrl-C, not a failure
        if node.context.ok():
            raise
    finally:
        if profiler is not None:
            profiler.disable()
            try:
                Path(profile_dir).mkdir(parents=True, exist_ok=True)
                profiler.dump_stats(str(Path(profile_dir) / f'{name}.prof'))
            except OSError as exc:  # never at the cost of the adapter's close()
                print(f'[WARN] [{name}]: ROBOT_CONTROL_PROFILE: {exc}', file=sys.stderr)
        close = getattr(adapter, 'close', None)
        if close is not None:
            close()
        flush_publishers(node)
        spinner.close()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return code


#: wall seconds a node that ends waits, at most, for its readers to acknowledge what it published
FLUSH_TIMEOUT_S = 1.0


def unacknowledged(publishers: Sequence[Any], timeout_s: float) -> list[str]:
    """Wait, all of them within one `timeout_s`, until every reliable reader has acknowledged
    what each publisher sent; the topics where some reader had not by then."""
    deadline = time.monotonic() + timeout_s
    late = []
    for pub in publishers:
        left = max(deadline - time.monotonic(), 0.0)
        try:
            acked = pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))
        except Exception:  # noqa: BLE001 - a writer already invalid: nothing left to wait for
            continue
        if not acked:
            late.append(pub.topic_name)
    return late


def flush_publishers(node: Node, timeout_s: float = FLUSH_TIMEOUT_S) -> bool:
    """Before a node that ends on its own destroys its writers: wait (bounded) until every
    reliable reader has acknowledged what they published. A writer that is gone cannot re-send,
    so a starved reader loses the tail (seen under CI load: a recorder missed a plant's last 16
    states). Skipped after a shutdown (SIGINT: the runner's ending). True when all were acked."""
    if not node.context.ok():
        return False
    late = unacknowledged(list(node.publishers), timeout_s)
    for topic in late:
        node.get_logger().info(f'{topic}: not every message was acknowledged within {timeout_s:g} s')
    return not late


class ReadyAnnouncer:
    """The start barrier's one message: a latched std_msgs/String on ``~/ready``, published
    once every given subscription has a matched publisher on *this* side of the match.

    A volatile reader drops what was published before its own side matched, and the two
    sides can be far apart under start-up load (seen: 0.7 s, 31 commands lost by a
    recorder). A plant with ``wait_for_ready`` takes its first step only after it has heard
    from every node it was told to wait for. ``poll()`` is cheap and does nothing once sent.
    A publisher whose first messages must reach volatile readers (the setpoints) is given
    with the number of subscriptions it must have matched on its own side first.
    """

    def __init__(self, node: Node, subscriptions: Sequence[Any], enabled: bool,
                 publishers: Sequence[tuple[Any, int]] = ()) -> None:
        from std_msgs.msg import String
        self.node, self.subs, self._cls = node, list(subscriptions), String
        self.pubs = [(p, n) for p, n in publishers if n > 0]
        self.pub = node.create_publisher(String, '~/ready', READY_QOS) if enabled else None

    def poll(self) -> None:
        if (self.pub is None or not all(s.get_publisher_count() >= 1 for s in self.subs)
                or not all(p.get_subscription_count() >= n for p, n in self.pubs)):
            return
        self.pub.publish(self._cls(data=','.join([s.topic_name for s in self.subs]
                                                 + [p.topic_name for p, _ in self.pubs])))
        self.pub = None
        self.node.get_logger().info('every subscription has a matched publisher: ready')


def ignore_sigint_during(func: Callable[[], Any]) -> Any:
    """Run func with SIGINT/SIGTERM deferred, so a finalizer is not cut in half."""
    old = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        return func()
    finally:
        for s, h in old.items():
            signal.signal(s, h)

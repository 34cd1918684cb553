"""What the thin nodes share: QoS, message conversion, parameters, and the main() wrapper.

QoS, on purpose:
- /joint_states, commands, tracking error: reliable, keep-last 10, volatile. Lockstep needs
  every message; a late joiner must never receive an old effort command.
- setpoints: reliable, keep-last 1000, transient-local, so a controller (or recorder) that
  matches after the first burst still receives the setpoints it needs.
- /clock: reliable keep-last 100 publisher, compatible with rclpy's best-effort time source.
- Publishers keep 100 samples of history (`PUBLISHER_DEPTH`): a reliable writer drops an
  unacknowledged sample once its history is full, and the recorder must get every one.
  Subscribers that act on the newest state keep 10.
"""
from __future__ import annotations

import gc
import json
import os
import signal
import sys
import time
from contextlib import ExitStack
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from robot_control.analysis import percentile_summary
from robot_control.config import unflatten
from robot_control.pairing import label_stamp, stamp_label
from robot_control.ros_env import require_loopback, use_profile_by_default
from robot_control.trajectory import Setpoint
from robot_control.validation import ConfigError, ModelError

#: Topic names as the nodes use them: relative, as ros2_control's (joint_state_broadcaster's
#: `joint_states`, the forward command controller's `<controller>/commands`), so that `__ns`
#: moves a whole stack and remaps work. The controller publishes its error on `~/tracking_error`.
STATE_NAME = 'joint_states'
COMMAND_NAME = 'effort_controller/commands'
SETPOINT_NAME = 'desired_trajectory'
CONTROLLER_NAME = 'computed_torque_controller'
TRACKING_ERROR_NAME = f'{CONTROLLER_NAME}/tracking_error'   # how a peer names the controller's ~/tracking_error
#: The same names resolved in the root namespace: what a stack without `__ns` uses, and its bag holds.
STATE_TOPIC = '/' + STATE_NAME
COMMAND_TOPIC = '/' + COMMAND_NAME
SETPOINT_TOPIC = '/' + SETPOINT_NAME
TRACKING_ERROR_TOPIC = '/' + TRACKING_ERROR_NAME
#: The plant's feed hold: trajectory time stands still while the plant is in its safe action.
FEED_HOLD_TOPIC = 'feed_hold'

STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
COMMAND_QOS = STATE_QOS
SETPOINT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
PUBLISHER_DEPTH = 100
STATE_PUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=PUBLISHER_DEPTH,
                           reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
COMMAND_PUB_QOS = STATE_PUB_QOS
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=PUBLISHER_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
#: Feed hold changes: few, and each one matters (a trajectory publisher that starts later gets them too).
FEED_HOLD_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: A node's one "all matched" message (ReadyAnnouncer): latched, so a plant that starts later still gets it.
READY_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)


class InputError(ValueError):
    """A message that cannot be used; the text is the one-line reason."""


def stamp_ns(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_stamp(ns: int) -> Time:
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def _finite(name: str, values: Sequence[float], n: int) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if arr.shape != (n,):
        raise InputError(f'{name} has {arr.shape[0] if arr.ndim else 0} values for {n} joints')
    if not np.all(np.isfinite(arr)):
        raise InputError(f'{name} contains NaN or inf')
    return arr


def _short(items: Sequence[Any], n: int = 8, width: int = 40) -> str:
    """A list for a log line: at most n items of at most width characters each."""
    shown = [repr(str(x)[:width]) for x in list(items)[:n]]
    more = f', ... ({len(items)} in all)' if len(items) > n else ''
    return '[' + ', '.join(shown) + more + ']'


def _order(names: Sequence[str], joints: Sequence[str], what: str) -> list[int] | None:
    """Index map from message order to model order; None when already in order."""
    if len(names) > 2 * len(joints) + 8:  # cheap, before anything that grows with a hostile message
        raise InputError(f'{what} has {len(names)} joint names for {len(joints)} joints')
    names = list(names)
    if names == list(joints):
        return None
    if len(set(names)) != len(names):
        raise InputError(f'{what} has duplicate joint names {_short(names)}')
    missing = [j for j in joints if j not in names]
    unknown = [n for n in names if n not in joints]
    if missing or unknown:
        raise InputError(f'{what} joint names do not match the model: missing {_short(missing)}, '
                         f'unknown {_short(unknown)}')
    return [names.index(j) for j in joints]


def joint_state_arrays(msg: JointState, joints: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """(q, qd) in model joint order, or InputError with the reason."""
    idx = _order(msg.name, joints, 'JointState')
    n = len(msg.name)
    q = _finite('JointState.position', msg.position, n)
    qd = _finite('JointState.velocity', msg.velocity, n)
    if idx is not None:
        q, qd = q[idx], qd[idx]
    return q, qd


def joint_state_msg(ns: int, joints: Sequence[str], q: np.ndarray, qd: np.ndarray, effort: np.ndarray) -> JointState:
    msg = JointState()
    msg.header.stamp = ns_stamp(ns)
    msg.name = list(joints)
    msg.position, msg.velocity, msg.effort = q.tolist(), qd.tolist(), effort.tolist()
    return msg


def setpoint_msg(ns: int, joints: Sequence[str], sp: Setpoint) -> JointTrajectory:
    """One JointTrajectory point; header.stamp is the time the setpoint is for."""
    msg = JointTrajectory()
    msg.header.stamp = ns_stamp(ns)
    msg.joint_names = list(joints)
    pt = JointTrajectoryPoint()
    pt.positions, pt.velocities, pt.accelerations = sp.q.tolist(), sp.qd.tolist(), sp.qdd.tolist()
    if sp.effort is not None:
        pt.effort = sp.effort.tolist()
    msg.points = [pt]
    return msg


def setpoint_from_msg(msg: JointTrajectory, joints: Sequence[str]) -> tuple[int, Setpoint]:
    """(stamp ns, Setpoint in model order) from a one-point JointTrajectory, or InputError."""
    if len(msg.points) != 1:
        raise InputError(f'setpoint has {len(msg.points)} points; expected exactly 1')
    idx = _order(msg.joint_names, joints, 'setpoint')
    n, pt = len(msg.joint_names), msg.points[0]
    q = _finite('setpoint.positions', pt.positions, n)
    qd = _finite('setpoint.velocities', pt.velocities, n)
    qdd = _finite('setpoint.accelerations', pt.accelerations, n)
    effort = _finite('setpoint.effort', pt.effort, n) if len(pt.effort) else None
    if idx is not None:
        q, qd, qdd = q[idx], qd[idx], qdd[idx]
        effort = None if effort is None else effort[idx]
    ns = stamp_ns(msg.header.stamp)
    return ns, Setpoint(ns / 1e9, q, qd, qdd, effort)


def command_msg(state_ns: int, tau: np.ndarray) -> Float64MultiArray:
    """An effort command that says which state (stamp, ns) it was computed for."""
    n = len(tau)
    msg = Float64MultiArray(data=tau.tolist())
    # the data stay the efforts in joint order: ros2_control's forward command controller takes them as they are
    msg.layout.dim = [MultiArrayDimension(label=stamp_label(state_ns), size=n, stride=n)]
    return msg


def command_stamp(msg: Float64MultiArray) -> int | None:
    """The stamp of the state a command answers, or None when it names none."""
    return label_stamp(msg.layout.dim[0].label) if msg.layout.dim else None


def feed_hold_msg(held: bool, since_ns: int, until_ns: int | None, why: str, source: str) -> DiagnosticArray:
    """A feed hold change as diagnostics: held since one state stamp, released at another."""
    msg = DiagnosticArray()
    msg.header.stamp = ns_stamp(until_ns if until_ns is not None else since_ns)
    st = DiagnosticStatus(level=DiagnosticStatus.WARN if held else DiagnosticStatus.OK, name='feed_hold',
                          message=why, hardware_id=source)
    st.values = [KeyValue(key='held', value='true' if held else 'false'),
                 KeyValue(key='since_ns', value=str(int(since_ns))),
                 KeyValue(key='until_ns', value='' if until_ns is None else str(int(until_ns)))]
    msg.status = [st]
    return msg


def parse_feed_hold(msg: DiagnosticArray) -> tuple[bool, int, int | None]:
    """(held, since_ns, until_ns) of a feed hold message, or InputError."""
    for st in msg.status:
        if st.name != 'feed_hold':
            continue
        kv = {v.key: v.value for v in st.values}
        try:
            held = {'true': True, 'false': False}[kv.get('held', '')]
            since = int(kv['since_ns'])
            until = int(kv['until_ns']) if kv.get('until_ns') else None
        except (KeyError, ValueError):
            raise InputError('feed_hold status without held/since_ns/until_ns') from None
        if since < 0 or (until is not None and until < since):
            raise InputError(f'feed_hold stamps out of order: since {since}, until {until}')
        return held, since, until
    raise InputError('no feed_hold status in the message')


def node_params(node: Node) -> dict[str, Any]:
    """All of a node's parameters as the nested mapping the core's config builders take."""
    flat = {name: p.value for name, p in node.get_parameters_by_prefix('').items() if name != 'use_sim_time'}
    return unflatten(flat)


def str_list(value: Any, name: str) -> list[str]:
    """A list parameter given as a string array or a comma/space separated string."""
    if value is None or value == '':
        return []
    if isinstance(value, str):
        return [v for v in value.replace(',', ' ').split() if v]
    if isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value):
        return [v.strip() for v in value if v.strip()]
    raise ConfigError(f'{name}: expected a list of strings, got {value!r}')


def declare(node: Node, name: str, default: Any, description: str) -> None:
    """Declare a node parameter with a description, unless the params file already set it."""
    from rcl_interfaces.msg import ParameterDescriptor
    if not node.has_parameter(name):
        node.declare_parameter(name, default, ParameterDescriptor(description=description))


def write_stats(path: str, stats: dict[str, Any]) -> None:
    """Write a node's counters as JSON, with its CPU time (user + system) so far."""
    stats = dict(stats, cpu_s=time.process_time())
    if path:
        tmp = Path(path).with_suffix('.tmp')
        tmp.write_text(json.dumps(stats, indent=1, default=float))
        tmp.replace(path)


def percentiles(samples: Sequence[float]) -> dict[str, float]:
    """The core's p50/p99/max summary plus the sample count, for node stats."""
    if not samples:
        return {}
    return dict(percentile_summary(samples), n=len(samples))


def realtime_scheduling(node: Node) -> None:
    """SCHED_FIFO at `realtime_priority` (0: off), memory locked, optional CPU affinity; one log line.

    Not permitted (no CAP_SYS_NICE or rtprio limit) is a warning and the node runs on at
    normal priority. Nothing here may busy-wait: every loop of ours blocks in rcl's wait.
    """
    from robot_control.nodes.realtime import apply_realtime, validate
    declare(node, 'realtime_priority', 0, 'SCHED_FIFO priority 1-99 for every thread (0: normal scheduling)')
    declare(node, 'realtime_cpus', '', 'Pin the process to these CPUs (e.g. "1" or "0,1"; empty: any)')
    declare(node, 'realtime_lock_memory', True, 'With realtime_priority: lock memory (mlockall)')
    prio = node.get_parameter('realtime_priority').value
    raw = node.get_parameter('realtime_cpus').value
    try:  # "1", "0,1", 1 or [0, 1]
        if isinstance(raw, int) and not isinstance(raw, bool):
            cpus = [raw]
        elif isinstance(raw, (list, tuple)) and all(isinstance(c, int) and not isinstance(c, bool) for c in raw):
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


def make_node(name: str) -> Node:
    return Node(name, automatically_declare_parameters_from_overrides=True)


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
        self._housekeeping, self._next = housekeeping, 0.0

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
                    self._deliver(sub, taken)

    def drain(self, timeout_sec: float = 0.1) -> int:
        """Wait up to timeout_sec for a message, then take every queued message of every
        subscription, in subscription order; returns how many. For nodes off the control
        loop (recorder, setpoint stream): one wake-up serves a whole batch."""
        if self.plain or not self.subs:  # as in spin_once
            self.executor.spin_once(timeout_sec=timeout_sec)
        else:
            self._wait(timeout_sec)
        return self.take_queued()

    def take_queued(self) -> int:
        """Take every queued message now (also after shutdown: what had arrived is kept)."""
        return sum(self.take_all(sub) for sub in self.subs)

    def take_all(self, sub: Any) -> int:
        """Take every queued message of one subscription now; returns how many."""
        n = 0
        while (taken := sub.handle.take_message(sub.msg_type, sub.raw)) is not None:
            self._deliver(sub, taken)
            n += 1
        return n

    def _wait(self, timeout_sec: float) -> list[int]:
        try:
            now = time.monotonic()
            if now >= self._next:
                self._next = now + self._housekeeping
                self.executor.spin_once(timeout_sec=0.0)
            ws = self._wait_set
            ws.clear_entities()
            for sub in self.subs:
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
        return ws.get_ready_entities('subscription')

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
    def _deliver(sub: Any, taken: tuple[Any, Any]) -> None:
        if sub._callback_type is sub.CallbackType.MessageOnly:
            sub.callback(taken[0])
        else:
            sub.callback(taken[0], taken[1])

    def close(self) -> None:
        self._stack.close()


def run(name: str, factory: Callable[[Node], Any], args: Sequence[str] | None = None) -> int:
    """Init rclpy on loopback, build the node's adapter, spin, and clean up.

    Invalid parameters end the process with exit code 2 and one line naming the parameter.
    SIGINT and SIGTERM shut down cleanly (the adapter's `close()` runs). A SIGINT that comes
    before rclpy's handler is installed (start-up) ends the process with 130, no traceback.
    """
    stage = ['start-up']
    try:
        return _run(name, factory, args, stage)
    except KeyboardInterrupt:
        rclpy.try_shutdown()
        print(f'[INFO] [{name}]: interrupted during {stage[0]}', file=sys.stderr)
        return 130


def _run(name: str, factory: Callable[[Node], Any], args: Sequence[str] | None, stage: list[str]) -> int:
    try:
        require_loopback()
    except RuntimeError as exc:
        print(f'[FATAL] [{name}]: {exc}', file=sys.stderr)
        return 2
    use_profile_by_default()
    try:
        rclpy.init(args=list(sys.argv if args is None else args))
        node = make_node(name)
    except RCLError as exc:  # e.g. a params file rcl cannot parse
        print(f'[FATAL] [{name}]: invalid parameter or arguments: {str(exc).splitlines()[0]}', file=sys.stderr)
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
    except RCLError:
        if node.context.ok():  # else: an rcl call raced the signal handler's shutdown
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
        spinner.close()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return code


class ReadyAnnouncer:
    """The start barrier's one message: a latched std_msgs/String on ``~/ready``, published
    once every given subscription has a matched publisher on *this* side of the match.

    A volatile reader drops what was published before its own side matched, and the two
    sides can be far apart under start-up load (seen: 0.7 s, 31 commands lost by a
    recorder). A plant with ``wait_for_ready`` takes its first step only after it has heard
    from every node it was told to wait for. ``poll()`` is cheap and does nothing once sent.
    """

    def __init__(self, node: Node, subscriptions: Sequence[Any], enabled: bool) -> None:
        from std_msgs.msg import String
        self.node, self.subs, self._cls = node, list(subscriptions), String
        self.pub = node.create_publisher(String, '~/ready', READY_QOS) if enabled else None

    def poll(self) -> None:
        if self.pub is None or not all(s.get_publisher_count() >= 1 for s in self.subs):
            return
        self.pub.publish(self._cls(data=','.join(s.topic_name for s in self.subs)))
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

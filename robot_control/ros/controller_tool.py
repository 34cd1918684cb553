"""``robot-control controller``: the stack's controllers (lifecycle) and trajectory goals from a shell.

    robot-control controller list [--timeout S]
    robot-control controller activate NAME [--switch-from OTHER] [--timeout S]
    robot-control controller deactivate NAME [--timeout S]
    robot-control controller send-trajectory FILE.yaml [--node /trajectory_publisher]
                                             [--timeout S] [--no-wait]

See docs/lifecycle.md and docs/trajectory_goals.md; `--help` shows the details below.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

from robot_control.ros.topic_tool import LIST_SETTLE_S, ToolSession

_EPILOG = """\
``list``: every managed controller on the domain (a node with ``lifecycle_msgs`` services and
a ``~/controller_state``): name, lifecycle state, law. ``activate`` configures first if
unconfigured; ``--switch-from OTHER`` deactivates OTHER right before, in the same session (two
service calls back to back: in lockstep the plant waits, so no state goes unanswered).
``deactivate``: the controller stops commanding; the plant applies its safe action.
``send-trajectory``: publishes the file's goal (a ``trajectory_msgs/JointTrajectory``) on the
trajectory publisher's ``~/joint_trajectory`` and prints its ``~/goal_status`` events until
the goal ends. The file::

    joint_names: [joint1, joint2]      # any order, a subset of the controller's joints
    start: 0.0                         # optional: header.stamp in s (0: start now)
    points:
      - {time_from_start: 1.0, positions: [0.5, -0.3]}
      - {time_from_start: 2.0, positions: [0.0, 0.0], velocities: [0.0, 0.0]}

The shell must name a private domain on loopback (``ROS_DOMAIN_ID`` and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``), as for ``robot-control topic``. Exit codes: 0 done
(goal succeeded); 1 the stack said no or did not answer (unknown controller, transition
refused, goal rejected/aborted/failed/preempted, timeout); 2 bad arguments, file or environment.
Every failure is one line on stderr.
"""

PROG = 'robot-control controller'
#: A goal file is small: refuse anything bigger before parsing it.
MAX_FILE_BYTES = 1 << 20
#: Events after which a goal is over, and whether that is success.
FINAL = {'succeeded': True, 'aborted': False, 'failed': False, 'preempted': False, 'rejected': False}


class UsageError(Exception):
    """Bad arguments, file or environment: one line, exit 2."""


class Failure(Exception):
    """The stack said no or did not answer: one line, exit 1."""


# -- the goal file (no rclpy needed) ---------------------------------------------------------

def _numbers(value: Any, where: str) -> list[float]:
    if not isinstance(value, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                              for v in value):
        raise UsageError(f'{where}: expected a list of numbers, got {str(value)[:80]!r}')
    out = [float(v) for v in value]
    if not all(math.isfinite(v) for v in out):
        raise UsageError(f'{where}: NaN or inf')
    return out


def load_goal(path: str) -> Any:
    """The goal file as a JointTrajectory, checked as the trajectory publisher checks goals
    (messages.goal_from_msg against the file's own joint names); UsageError with one line."""
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from robot_control.bag.reader import BagError, load_bag_yaml
    from robot_control.ros.messages import InputError, goal_from_msg, ns_stamp, seconds_duration
    p = Path(path)
    try:
        if p.stat().st_size > MAX_FILE_BYTES:
            raise UsageError(f'{path}: larger than {MAX_FILE_BYTES} bytes; not a goal file')
        text = p.read_bytes()
    except OSError as exc:
        raise UsageError(f'{path}: {exc.strerror or exc}') from None
    try:
        data = load_bag_yaml(text, path)
    except BagError as exc:  # UnsafeBagError is one too: aliases, depth
        raise UsageError(str(exc)) from None
    if not isinstance(data, dict):
        raise UsageError(f'{path}: expected a mapping with joint_names and points')
    unknown = sorted(set(data) - {'joint_names', 'points', 'start'})
    if unknown:
        raise UsageError(f'{path}: unknown keys {unknown} (expected joint_names, points, start)')
    names = data.get('joint_names')
    if not isinstance(names, list) or not names or not all(isinstance(n, str) and n for n in names):
        raise UsageError(f'{path}: joint_names: expected a non-empty list of names')
    points = data.get('points')
    if not isinstance(points, list) or not points:
        raise UsageError(f'{path}: points: expected a non-empty list')
    msg = JointTrajectory()
    msg.joint_names = list(names)
    start = data.get('start', 0.0)
    if isinstance(start,
                  bool) or not isinstance(start, (int, float)) or not (math.isfinite(start) and start >= 0):
        raise UsageError(f'{path}: start: expected a time >= 0 in s, got {start!r}')
    msg.header.stamp = ns_stamp(int(round(float(start) * 1e9)))
    for i, pt in enumerate(points):
        where = f'{path}: points[{i}]'
        if not isinstance(pt, dict):
            raise UsageError(f'{where}: expected a mapping')
        bad = sorted(set(pt) - {'time_from_start', 'positions', 'velocities', 'accelerations'})
        if bad:
            raise UsageError(f'{where}: unknown keys {bad}')
        t = pt.get('time_from_start')
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not (math.isfinite(t) and t >= 0):
            raise UsageError(f'{where}: time_from_start: expected a time >= 0 in s, got {t!r}')
        out = JointTrajectoryPoint()
        out.positions = _numbers(pt.get('positions'), f'{where}.positions')
        for key in ('velocities', 'accelerations'):
            if key in pt:
                setattr(out, key, _numbers(pt[key], f'{where}.{key}'))
        out.time_from_start = seconds_duration(t)
        msg.points.append(out)
    try:
        goal_from_msg(msg, list(names))
    except InputError as exc:
        raise UsageError(f'{path}: {exc}') from None
    return msg


# -- rclpy side ------------------------------------------------------------------------------

class _Session(ToolSession):
    """The topic tool's session (context, node, executor), plus service calls."""

    def __init__(self) -> None:
        super().__init__('controller_tool', enable_rosout=True)
        self._clients: dict[str, Any] = {}

    def spin_until(self, pred: Any, timeout: float) -> Any:
        end = time.monotonic() + timeout
        while True:
            value = pred()
            if value or time.monotonic() >= end:
                return value
            self.executor.spin_once(timeout_sec=0.02)

    def client(self, srv_type: Any, name: str, timeout: float) -> Any:
        """A client of service ``name``, made once per session and ready (its server discovered):
        a switch makes both of its clients before the first call, so no discovery falls between
        the deactivation and the activation."""
        cli = self._clients.get(name)
        if cli is None:
            cli = self._clients[name] = self.node.create_client(srv_type, name)
        if not self.spin_until(cli.service_is_ready, timeout):
            raise Failure(f'no service {name} within {timeout:g} s on ROS_DOMAIN_ID='
                          f'{os.environ.get("ROS_DOMAIN_ID")} (is the node running?)')
        return cli

    def call(self, srv_type: Any, name: str, request: Any, timeout: float) -> Any:
        fut = self.client(srv_type, name, timeout).call_async(request)
        if not self.spin_until(fut.done, timeout):
            raise Failure(f'{name}: no reply within {timeout:g} s')
        return fut.result()


def _name(name: str) -> str:
    name = name.strip()
    if not name or any(c.isspace() for c in name):
        raise UsageError(f'not a node name: {name!r}')
    return name if name.startswith('/') else '/' + name


def get_state(s: _Session, node: str, timeout: float) -> str:
    from lifecycle_msgs.srv import GetState
    return str(s.call(GetState, f'{node}/get_state', GetState.Request(), timeout).current_state.label)


def transition(s: _Session, node: str, label: str, timeout: float) -> None:
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState

    from robot_control.ros.messages import TRANSITION_GOAL
    req = ChangeState.Request(transition=Transition(label=label))
    try:
        res = s.call(ChangeState, f'{node}/change_state', req, min(timeout, 2.0))
    except Failure:
        if timeout <= 2.0 or label not in TRANSITION_GOAL:
            raise
        # the reply may be lost (a new client's reader not matched yet): the state says whether it happened
        if get_state(s, node, timeout) == TRANSITION_GOAL[label]:
            return
        res = s.call(ChangeState, f'{node}/change_state', req, timeout)
    if not res.success:
        raise Failure(f'{node}: transition {label} refused (state {get_state(s, node, timeout)})')


def claim_holder(s: _Session, node: str, wait: float = 1.0) -> tuple[str, str] | None:
    """Who else claims the command interface of ``node`` (docs/lifecycle.md): (holder, command
    topic) from the latched claim topics that ``node`` publishes, or None."""
    from std_msgs.msg import Header

    from robot_control.ros.messages import stamp_ns
    from robot_control.ros.names import CLAIM_SUB_QOS
    ns, _, base = node.rpartition('/')
    topics = [t for t, _ in s.node.get_publisher_names_and_types_by_node(base, ns or '/')
              if t.endswith('/claim')]
    claims: dict[str, tuple[int, str]] = {}

    def on_claim(topic: str, msg: Any) -> None:
        if msg.frame_id and msg.frame_id != node:
            if stamp_ns(msg.stamp):
                claims[msg.frame_id] = (stamp_ns(msg.stamp), topic)
            else:
                claims.pop(msg.frame_id, None)
    for t in topics:
        s.node.create_subscription(Header, t, lambda m, t=t: on_claim(t, m), CLAIM_SUB_QOS)
    s.spin_until(lambda: False, wait)
    if not claims:
        return None
    holder, (_, topic) = min(claims.items(), key=lambda kv: (kv[1][0], kv[0]))
    return holder, topic[:-len('/claim')].lstrip('/')


def law_of(s: _Session, node: str, timeout: float) -> str:
    from rcl_interfaces.srv import GetParameters
    try:
        res = s.call(GetParameters, f'{node}/get_parameters',
                     GetParameters.Request(names=['controller.law']), timeout)
    except Failure:
        return '?'
    return res.values[0].string_value if res.values else '?'


#: `controller list` waits at least this long (s): a controller started just before is then listed.
LIST_MIN_WAIT_S = 1.0


#: How long `controller list` asks a lifecycle node whose controller_state topic is not known yet
#: for its controller.law (s): a foreign lifecycle node answers with none, or not at all.
LAW_PROBE_S = 2.0


def controllers(s: _Session, wait: float) -> list[str]:
    """Nodes with a lifecycle get_state service that are controllers: a controller_state topic,
    or, where that topic is not known yet, a controller.law parameter. Listed after
    LIST_MIN_WAIT_S once the set has not changed for LIST_SETTLE_S and every node seen has its
    services known (discovery fills the graph in over a fraction of a second, longer on a
    loaded machine), at most ``wait`` s. A node's services and its topics are discovered apart:
    Q27 listed the second controller only, its services known before the first one's topic."""
    def found() -> list[str]:
        services = {n for n, types in s.node.get_service_names_and_types()
                    if 'lifecycle_msgs/srv/GetState' in types and n.endswith('/get_state')}
        return sorted(n[:-len('/get_state')] for n in services if n[:-len('/get_state')])

    def complete() -> bool:
        """Every node in the graph has its services known (each rclpy node serves parameters):
        a node is named as soon as its participant is, its endpoints come later."""
        me = s.node.get_fully_qualified_name()
        for name, ns in s.node.get_node_names_and_namespaces():
            if f'{ns.rstrip("/")}/{name}' != me and not s.node.get_service_names_and_types_by_node(name, ns):
                return False
        return True
    start = time.monotonic()
    seen, changed = found(), start
    while (t := time.monotonic()) - start < wait:
        if seen and t - start >= LIST_MIN_WAIT_S and t - changed >= LIST_SETTLE_S and complete():
            break
        s.spin_for(0.05)
        now = found()
        if now != seen:
            seen, changed = now, time.monotonic()
    topics = {n for n, _ in s.node.get_topic_names_and_types()}
    return [n for n in seen if n + '/controller_state' in topics
            or law_of(s, n, min(LAW_PROBE_S, wait)) not in ('', '?')]


def cmd_list(s: _Session, a: argparse.Namespace) -> int:
    names = controllers(s, a.timeout)
    if not names:
        raise Failure(f'no controller found on ROS_DOMAIN_ID={os.environ.get("ROS_DOMAIN_ID")} within '
                      f'{a.timeout:g} s')
    for n in names:
        print(f'{n}  {get_state(s, n, a.timeout)}  law {law_of(s, n, a.timeout)}', flush=True)
    return 0


def activate(s: _Session, node: str, timeout: float) -> None:
    """The activate transition; refused because another controller is active on the command
    interface: Failure with the one line that names it."""
    try:
        transition(s, node, 'activate', timeout)
    except Failure:
        found = claim_holder(s, node)
        if found is None:
            raise
        from robot_control.ros.names import claim_refusal
        raise Failure(f'{node}: {claim_refusal(*found)}') from None


def _set_int(s: _Session, node: str, name: str, value: int, timeout: float) -> str:
    """Set one integer parameter; '' if set, else the node's reason."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    req = SetParameters.Request(parameters=[Parameter(name=name, value=ParameterValue(
        type=ParameterType.PARAMETER_INTEGER, integer_value=value))])
    result = s.call(SetParameters, f'{node}/set_parameters', req, timeout).results[0]
    return '' if result.successful else str(result.reason)


def _state_clock(s: _Session, node: str, timeout: float) -> tuple[int, float]:
    """The newest state stamp ``node`` answers (its ~/controller_state) and how fast the stamps
    run against the wall clock (1 in realtime; lockstep runs as fast as it can)."""
    from trajectory_msgs.msg import JointTrajectory

    from robot_control.ros.messages import stamp_ns
    from robot_control.ros.names import STATE_PUB_QOS
    seen: list[tuple[int, float]] = []
    sub = s.node.create_subscription(JointTrajectory, f'{node}/controller_state',
                                     lambda m: seen.append((stamp_ns(m.header.stamp), time.monotonic())),
                                     STATE_PUB_QOS)
    try:
        if not s.spin_until(lambda: seen, timeout):
            raise Failure(f'{node}: no state answered within {timeout:g} s (no plant running?)')
        s.spin_for(0.1)
        (t0, w0), (t1, w1) = seen[0], seen[-1]
        return t1, max(1.0, (t1 - t0) / 1e9 / max(w1 - w0, 1e-3))
    finally:
        s.node.destroy_subscription(sub)


def handover(s: _Session, other: str, node: str, lead: float, timeout: float) -> int:
    """Hand the command interface from ``other`` to ``node`` at a state stamp ``lead`` s (wall)
    ahead (docs/lifecycle.md): ``other`` answers the states before it, ``node`` those from it,
    whatever the latency of the calls. Returns the stamp."""
    from lifecycle_msgs.srv import ChangeState
    from rcl_interfaces.srv import SetParameters
    # every client first, each set_parameters used once (an empty set): a request that a new
    # client sends before the server has matched it waits for the writer's next heartbeat
    for n in (other, node):
        s.call(SetParameters, f'{n}/set_parameters', SetParameters.Request(), timeout)
    s.client(ChangeState, f'{node}/change_state', timeout)
    for _ in range(3):
        newest, speed = _state_clock(s, other, timeout)
        at = newest + int(lead * speed * 1e9)
        why = _set_int(s, other, 'handover.stop_at', at, timeout)
        if not why:
            break
        if 'not after the newest state' not in why:
            raise Failure(f'{other}: {why}')
        lead *= 4   # passed before the set arrived: a longer lead
    else:
        raise Failure(f'{other}: the handover stamp passed before the set arrived, 3 times; retry')
    try:
        why = _set_int(s, node, 'handover.start_at', at, timeout)
        if why:
            raise Failure(f'{node}: {why}')
        activate(s, node, timeout)
    except Failure:
        _set_int(s, other, 'handover.stop_at', 0, timeout)   # it keeps commanding
        raise
    # the old one deactivates itself at the stamp
    if not s.spin_until(lambda: get_state(s, other, timeout) == 'inactive', timeout + lead * 4):
        raise Failure(f'{other}: still active after the handover at t={at / 1e9:.3f} s')
    return at


def cmd_activate(s: _Session, a: argparse.Namespace) -> int:
    node = _name(a.name)
    other = _name(a.switch_from) if a.switch_from else None
    if other == node:
        raise UsageError('--switch-from names the controller to activate')
    state = get_state(s, node, a.timeout)
    if other is not None:
        get_state(s, other, a.timeout)  # both answer before either changes
    if state == 'unconfigured':
        transition(s, node, 'configure', a.timeout)
        state = 'inactive'
    if state == 'finalized':
        raise Failure(f'{node}: finalized (restart the node)')
    if other is not None and get_state(s, other, a.timeout) == 'active':
        if state == 'active':   # (the claim keeps two from being active; kept for a foreign node)
            transition(s, other, 'deactivate', a.timeout)
            print(f'{other} deactivated, {node} already active', flush=True)
            return 0
        at = handover(s, other, node, a.handover_lead, a.timeout)
        print(f'{other} deactivated, {node} activated: handover at the state t={at / 1e9:.3f} s',
              flush=True)
        return 0
    if state == 'active':
        print(f'{node} already active', flush=True)
        return 0
    activate(s, node, a.timeout)
    print(f'{node} activated', flush=True)
    return 0


def cmd_deactivate(s: _Session, a: argparse.Namespace) -> int:
    node = _name(a.name)
    state = get_state(s, node, a.timeout)
    if state != 'active':
        print(f'{node} already {state}', flush=True)
        return 0
    transition(s, node, 'deactivate', a.timeout)
    print(f'{node} deactivated', flush=True)
    return 0


def cmd_send_trajectory(s: _Session, a: argparse.Namespace, msg: Any) -> int:
    from diagnostic_msgs.msg import DiagnosticStatus
    from trajectory_msgs.msg import JointTrajectory

    from robot_control.ros.messages import goal_event
    from robot_control.ros.names import GOAL_QOS, GOAL_STATUS_QOS
    node = _name(a.node)
    events: list[tuple[int, str, str, str]] = []
    # our goal's first event echoes this tag: the latched events of earlier goals may come after
    # any fixed wait on a loaded machine, and then looked like ours (goal 1 "succeeded")
    msg.header.frame_id = tag = f'robot-control-{os.getpid()}-{time.time_ns()}'

    def on_status(st: DiagnosticStatus) -> None:
        ev = goal_event(st)
        if ev is not None:
            events.append((*ev, st.message, next((kv.value for kv in st.values if kv.key == 'tag'), '')))
    s.node.create_subscription(DiagnosticStatus, f'{node}/goal_status', on_status, GOAL_STATUS_QOS)
    pub = s.node.create_publisher(JointTrajectory, f'{node}/joint_trajectory', GOAL_QOS)
    if not s.spin_until(lambda: pub.get_subscription_count() >= 1, a.timeout):
        raise Failure(f'no subscriber on {node}/joint_trajectory within {a.timeout:g} s on ROS_DOMAIN_ID='
                      f'{os.environ.get("ROS_DOMAIN_ID")} (is the trajectory publisher running?)')
    seen = 0
    pub.publish(msg)
    duration = max(p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in msg.points)
    ours: list[int] = []

    def answered() -> bool:
        nonlocal seen
        for goal, state, text, echoed in events[seen:]:
            if not ours and echoed == tag and state in ('accepted', 'rejected'):
                ours.append(goal)
            if ours and goal == ours[0]:
                print(f'goal {goal} {text}', flush=True)
                if state in FINAL:
                    seen = len(events)
                    ours.append(-1 if FINAL[state] else -2)
                    return True
        seen = len(events)
        return bool(ours) and not a.wait
    limit = a.timeout + (duration if a.wait else 0.0)
    if not s.spin_until(answered, limit):
        raise Failure(f'{"no answer to the goal" if not ours else f"goal {ours[0]} not finished"} within '
                      f'{limit:g} s')
    if len(ours) < 2:
        return 0  # --no-wait: accepted
    if ours[1] == -2:
        raise Failure(f'goal {ours[0]} did not succeed')
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__, epilog=_EPILOG,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest='command', required=True)
    lst = sub.add_parser('list', help='the managed controllers on the domain: name, state, law')
    lst.add_argument('--timeout', type=float, default=6.0,
                     help='longest discovery time (s); it lists once the graph is still for 0.5 s')
    act = sub.add_parser('activate', help='activate a controller (configure first if unconfigured)')
    act.add_argument('name')
    act.add_argument('--switch-from', default=None, metavar='OTHER',
                     help='take over from OTHER at a state stamp: OTHER answers the states before it')
    act.add_argument('--handover-lead', type=float, default=1.0, metavar='S',
                     help='the handover stamp is this far ahead of the newest state (s of wall time)')
    act.add_argument('--timeout', type=float, default=10.0, help='per service call (s)')
    de = sub.add_parser('deactivate', help='deactivate a controller (the plant applies its safe action)')
    de.add_argument('name')
    de.add_argument('--timeout', type=float, default=10.0, help='per service call (s)')
    st = sub.add_parser('send-trajectory',
                        help="send a goal (YAML) to the trajectory publisher's ~/joint_trajectory")
    st.add_argument('file')
    st.add_argument('--node', default='/trajectory_publisher',
                    help='the trajectory publisher (default %(default)s)')
    st.add_argument('--timeout', type=float, default=30.0,
                    help='for discovery, and beyond the goal duration for its end (s)')
    st.add_argument('--no-wait', dest='wait', action='store_false', help='return once accepted')
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    session = None
    try:
        try:
            a = build_parser().parse_args(argv)
        except SystemExit as exc:  # --help: 0; bad arguments: argparse printed the usage and the error
            return int(exc.code or 0)
        if getattr(a, 'timeout', 1.0) <= 0 or not math.isfinite(a.timeout):
            raise UsageError(f'--timeout: must be > 0, got {a.timeout}')
        msg = load_goal(a.file) if a.command == 'send-trajectory' else None  # before any DDS
        from robot_control.ros import env as ros_env
        problems = ros_env.check_loopback()
        if problems:
            raise UsageError('; '.join(problems) + '. Set a private domain on loopback first, e.g. '
                             '`export ROS_DOMAIN_ID=57 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST` (the '
                             'nodes\' domain)')
        os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
        session = _Session()
        if a.command == 'send-trajectory':
            return cmd_send_trajectory(session, a, msg)
        return {'list': cmd_list, 'activate': cmd_activate,
                'deactivate': cmd_deactivate}[a.command](session, a)
    except UsageError as exc:
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        return 2
    except Failure as exc:
        print(f'{PROG}: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    except Exception as exc:  # never a traceback for the user
        if type(exc).__name__ == 'ExternalShutdownException':
            return 130
        print(f'{PROG}: error: {type(exc).__name__}: {str(exc)[:300]}', file=sys.stderr)
        return 1
    finally:
        if session is not None:
            try:
                session.close()
            except Exception:
                pass


if __name__ == '__main__':
    sys.exit(main())

"""Message conversion for the thin nodes: JointState, setpoints, trajectory goals, paired commands, feed hold.

Every parser checks lengths, names and finiteness first and raises InputError with a
one-line reason; nothing here logs.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from robot_control.joint_trajectory import MAX_GOAL_POINTS, JointGoal, Waypoint
from robot_control.pairing import label_stamp, stamp_label
from robot_control.trajectory import Setpoint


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


def goal_from_msg(msg: JointTrajectory, joints: Sequence[str]) -> tuple[int, JointGoal]:
    """(start stamp ns, 0 = now; the goal in model indices) of a multi-point goal, or InputError.

    JTC's checks: known joint names (any order, a subset), at least one point, one position
    per name, velocities and accelerations empty or one per name, no efforts (the publisher
    computes the model torque), time_from_start strictly increasing, finite values.
    """
    names = list(msg.joint_names)
    if len(names) > 2 * len(joints) + 8:  # cheap, before anything that grows with a hostile message
        raise InputError(f'goal has {len(names)} joint names for {len(joints)} joints')
    if len(set(names)) != len(names):
        raise InputError(f'goal has duplicate joint names {_short(names)}')
    unknown = [n for n in names if n not in joints]
    if unknown:
        raise InputError(f'goal has unknown joints {_short(unknown)} (the controller has {_short(joints)})')
    if len(msg.points) > MAX_GOAL_POINTS:
        raise InputError(f'goal has {len(msg.points)} points; at most {MAX_GOAL_POINTS}')
    points = []
    for i, pt in enumerate(msg.points):
        if len(pt.effort):
            raise InputError(f'goal point {i} has efforts: not supported (the model torque is computed here)')
        t = int(pt.time_from_start.sec) + int(pt.time_from_start.nanosec) * 1e-9
        opt = lambda v: np.asarray(v, dtype=float) if len(v) else None  # noqa: E731
        points.append(Waypoint(t, np.asarray(pt.positions, dtype=float), opt(pt.velocities), opt(pt.accelerations)))
    try:
        goal = JointGoal.checked([joints.index(n) for n in names], len(joints), points)
    except ValueError as exc:
        raise InputError(f'goal: {exc}') from None
    return stamp_ns(msg.header.stamp), goal


def goal_status_msg(goal: int, state: str, level: bytes, text: str, values: dict[str, Any]) -> DiagnosticStatus:
    """A goal event for scripts: name 'goal', message the state, values goal id, state and `values`."""
    st = DiagnosticStatus(level=level, name='goal', message=f'{state}: {text}'[:2000], hardware_id=str(goal))
    st.values = [KeyValue(key='goal', value=str(int(goal))), KeyValue(key='state', value=state)]
    st.values += [KeyValue(key=k, value=str(v)[:2000]) for k, v in values.items()]
    return st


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

"""Message conversion for the thin nodes: JointState, setpoints, trajectory goals, paired commands, feed hold.

Every parser checks lengths, names and finiteness first and raises InputError with a
one-line reason; nothing here logs.
"""

from __future__ import annotations

import importlib
import math
import struct
from collections.abc import Sequence
from functools import lru_cache
from typing import Any

import numpy as np
from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from robot_control.core.joint_trajectory import MAX_GOAL_POINTS, JointGoal, Waypoint
from robot_control.core.pairing import feed_hold_stamps, label_stamp, stamp_label
from robot_control.core.trajectory import Setpoint
from robot_control.core.validation import ConfigError


def message_class(type_name: str, hint: str = '') -> Any:
    """The Python message class of ``pkg/msg/Type`` (or ``pkg/Type``); ConfigError if the name is
    not of that form or the type is not installed (``hint`` then ends the message)."""
    parts = type_name.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or not all(parts) or parts[1] != 'msg':
        raise ConfigError(f'message type {type_name!r} is not of the form pkg/msg/Type')
    pkg, _, name = parts
    try:
        return getattr(importlib.import_module(f'{pkg}.msg'), name)
    except (ImportError, AttributeError):
        raise ConfigError(f'message type {type_name} is not installed (no Python module {pkg}.msg.{name})'
                          + (f'; {hint}' if hint else '')) from None


class InputError(ValueError):
    """A message that cannot be used; the text is the one-line reason."""


def stamp_ns(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_stamp(ns: int) -> Time:
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def seconds_duration(t: float) -> Duration:
    """A builtin_interfaces/Duration of `t` >= 0 seconds (a time_from_start), to the nanosecond."""
    sec = math.floor(t)
    nanosec = int(round((t - sec) * 1e9))
    if nanosec == 1_000_000_000:   # t a hair below a whole second
        sec, nanosec = sec + 1, 0
    return Duration(sec=int(sec), nanosec=nanosec)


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


#: Room in a serialized message beyond what its joints need (a header's frame_id, a command's
#: layout label, CDR padding): a valid message is never near it, a hostile one is cut off cheaply.
SIZE_SLACK = 1024


@lru_cache(maxsize=8)
def max_state_bytes(joints: tuple[str, ...]) -> int:
    """The serialized size a JointState of these joints can need (every array full), plus SIZE_SLACK."""
    n = len(joints)
    return len(serialize_message(JointState(name=list(joints), position=[0.0] * n, velocity=[0.0] * n,
                                            effort=[0.0] * n))) + SIZE_SLACK


#: A setpoint message carries 1 to this many points, point i for header.stamp + its time_from_start
#: (JTC's trajectory layout). The stream sends a top-up in messages of at most this many: a publish
#: costs 56-91 us of CPU in Fast DDS, building a point 2-4 us. A message is taken whole, between
#: states: 10 points (a 1 kHz poll) take the controller about 140 us, 50 took 600 us.
MAX_SETPOINT_POINTS = 10


@lru_cache(maxsize=8)
def max_setpoint_bytes(joints: tuple[str, ...]) -> int:
    """The serialized size a setpoint message of these joints can need (MAX_SETPOINT_POINTS points,
    every array full), plus SIZE_SLACK."""
    sp = Setpoint(0.0, *(np.zeros(len(joints)),) * 3, np.zeros(len(joints)))
    return len(serialize_message(setpoints_msg(joints, [(k, sp) for k in range(MAX_SETPOINT_POINTS)]))) \
        + SIZE_SLACK


@lru_cache(maxsize=8)
def max_command_bytes(n: int) -> int:
    """The serialized size a paired command of n joints can need, plus SIZE_SLACK."""
    return len(serialize_message(command_msg(2**63 - 1, np.zeros(n)))) + SIZE_SLACK


def deserialize(raw: bytes, msg_type: Any, limit: int, what: str) -> Any:
    """The message in `raw` (serialized, as a raw subscription takes it), or InputError.

    The size is checked first: deserialising costs in proportion to the message (measured: a
    2.8 MB JointState of 10^5 names, 24 ms, five periods), the check costs nothing."""
    if len(raw) > limit:
        raise InputError(f'{what} of {len(raw)} bytes, more than the {limit} bytes a valid one can need')
    try:
        return deserialize_message(raw, msg_type)
    except RuntimeError as exc:  # rclpy's RMWError: bytes that are not a valid message of this type
        raise InputError(f'{what} cannot be deserialized: {str(exc)[:100]}') from None


class _Unsure(Exception):
    """Bytes the peek cannot be sure of: the full deserialisation decides."""


_U32 = {e: struct.Struct(e + 'I').unpack_from for e in '<>'}


class _Cdr:
    """A reader of the plain CDR (XCDR1) that Fast DDS writes for ROS 2 messages: just enough to
    see names and array lengths without building the Python message (deserialising a small
    JointState costs 20-50 us here; most of a rejection under a flood)."""

    def __init__(self, raw: bytes) -> None:
        if len(raw) < 8 or raw[0] != 0 or raw[1] not in (0, 1):  # CDR_BE or CDR_LE, else unsure
            raise _Unsure
        self.raw, self.o, self.e = raw, 4, '<' if raw[1] == 1 else '>'
        self._u32 = _U32[self.e]

    def _align(self, n: int) -> None:
        self.o += -(self.o - 4) % n  # aligned from the end of the encapsulation header

    def u32(self) -> int:
        self._align(4)
        (v,) = self._u32(self.raw, self.o)
        self.o += 4
        return int(v)

    def string(self) -> str:
        n = self.u32()
        end = self.o + n
        if n == 0 or end > len(self.raw) or self.raw[end - 1] != 0:
            raise _Unsure
        text = self.raw[self.o:end - 1].decode()
        self.o = end
        return text

    def strings(self, most: int) -> list[str]:
        n = self.u32()
        if n > most:
            raise _Unsure
        return [self.string() for _ in range(n)]

    def doubles(self) -> np.ndarray:
        n = self.u32()
        if n == 0:
            return np.empty(0)
        self._align(8)
        end = self.o + 8 * n
        if end > len(self.raw):
            raise _Unsure
        arr = np.frombuffer(self.raw, dtype=self.e + 'f8', count=n, offset=self.o)
        self.o = end
        return arr

    def end(self, slack: int = 0) -> None:
        """The bytes are read to their end: the serializer pads it (rclpy's serialize_message up to
        about 8 bytes a trajectory point more, the `slack`; DDS delivers the exact length); more
        left over means a misread."""
        if not 0 <= len(self.raw) - self.o < 32 + slack:
            raise _Unsure


_PEEK_ERRORS = (_Unsure, struct.error, ValueError)  # ValueError: bad UTF-8, a bad buffer


def _peek_state(raw: bytes, n: int) -> tuple[list[str], np.ndarray, np.ndarray] | None:
    """(names, position, velocity) of a serialized JointState, or None when unsure."""
    peek = _peek_stamped_state(raw, n)
    return None if peek is None else peek[1:]


def _peek_stamped_state(raw: bytes, n: int) -> tuple[int, list[str], np.ndarray, np.ndarray] | None:
    """(header stamp in ns, names, position, velocity) of a serialized JointState, or None when
    unsure. The whole message is read (frame id, effort, the end): what it gives is what the
    full deserialisation would."""
    try:
        c = _Cdr(raw)
        sec, nanosec = c.u32(), c.u32()
        c.string()
        names = c.strings(2 * n + 8)
        pos, vel = c.doubles(), c.doubles()
        c.doubles()
        c.end()
        return _int32(sec) * 1_000_000_000 + nanosec, names, pos, vel
    except _PEEK_ERRORS:
        return None


#: (positions, velocities, accelerations, effort, time_from_start sec, nanosec): the arrays as
#: sequences of float or numpy arrays
_Point = tuple[Any, Any, Any, Any, int, int]


def _int32(v: int) -> int:
    return v - ((v >> 31) << 32)


def _peek_setpoint(raw: bytes, n: int) -> tuple[int, list[str], list[_Point]] | None:
    """(header stamp in ns, joint names, points as (positions, velocities, accelerations, effort,
    time_from_start sec, nanosec)) of a serialized JointTrajectory, or None when unsure. The whole
    message is read."""
    try:
        c = _Cdr(raw)
        sec, nanosec = c.u32(), c.u32()
        c.string()
        names = c.strings(2 * n + 8)
        count = c.u32()
        if count > MAX_SETPOINT_POINTS:
            raise _Unsure
        points = []
        for _ in range(count):
            arrays = (c.doubles(), c.doubles(), c.doubles(), c.doubles())
            points.append((*arrays, _int32(c.u32()), c.u32()))
        c.end(slack=8 * count)
        return _int32(sec) * 1_000_000_000 + nanosec, names, points
    except _PEEK_ERRORS:
        return None


def _peek_command(raw: bytes) -> tuple[str | None, np.ndarray] | None:
    """(label of the first layout dimension or None, data) of a serialized Float64MultiArray.

    None when unsure.
    """
    try:
        c = _Cdr(raw)
        dims = c.u32()
        if dims > 8:
            raise _Unsure
        labels = []
        for _ in range(dims):
            labels.append(c.string())
            c.u32(), c.u32()
        c.u32()  # data_offset
        data = c.doubles()
        c.end()
        return (labels[0] if labels else None), data
    except _PEEK_ERRORS:
        return None


def _name_count(raw: bytes) -> int | None:
    """The length of the first string sequence after the header (a JointState's or a
    JointTrajectory's joint names), read without the rest, or None when unsure."""
    try:
        c = _Cdr(raw)
        c.u32(), c.u32(), c.string()
        return c.u32()
    except _PEEK_ERRORS:
        return None


def _too_large(raw: bytes, limit: int, n: int, what: str) -> None:
    """InputError if raw is larger than limit, saying why in _order's words when the names are too many."""
    if len(raw) > limit:
        count = _name_count(raw)
        if count is not None and count > 2 * n + 8:
            raise InputError(f'{what} has {count} joint names for {n} joints')
        raise InputError(f'{what} of {len(raw)} bytes, more than the {limit} bytes a valid one can need')


def receive_joint_state(raw: bytes, joints: Sequence[str]) -> tuple[JointState, np.ndarray, np.ndarray]:
    """(message, q, qd in model order) from a serialized JointState, or InputError.

    Cheapest first: the size, then the names and arrays as the bytes have them (the same checks
    and reasons as joint_state_arrays); only a message that passes them is deserialised."""
    limit = max_state_bytes(tuple(joints))
    _too_large(raw, limit, len(joints), 'JointState')
    peek = _peek_state(raw, len(joints))
    if peek is not None:
        _state_arrays(*peek, joints)
    msg = deserialize(raw, JointState, limit, 'JointState')
    return (msg, *joint_state_arrays(msg, joints))


def receive_state(raw: bytes, joints: Sequence[str]) -> tuple[int, np.ndarray, np.ndarray]:
    """(stamp ns, q, qd in model order) from a serialized JointState, or InputError: the checks
    and reasons of receive_joint_state, without building the message when the bytes read as one
    (deserialising it cost about a tenth of a lockstep step in the controller)."""
    limit = max_state_bytes(tuple(joints))
    _too_large(raw, limit, len(joints), 'JointState')
    peek = _peek_stamped_state(raw, len(joints))
    if peek is not None:  # copies: the peeked arrays are views of the message's bytes
        q, qd = _state_arrays(*peek[1:], joints)
        return peek[0], np.array(q), np.array(qd)
    msg = deserialize(raw, JointState, limit, 'JointState')
    return (stamp_ns(msg.header.stamp), *joint_state_arrays(msg, joints))


def receive_setpoints(raw: bytes, joints: Sequence[str]) -> list[tuple[int, Setpoint]]:
    """[(stamp ns, Setpoint in model order)] of a serialized setpoint message, or InputError;
    checked as receive_joint_state (size, then a peek with setpoints_from_msg's checks;
    deserialised only when the peek is unsure)."""
    limit = max_setpoint_bytes(tuple(joints))
    _too_large(raw, limit, len(joints), 'setpoint')
    peek = _peek_setpoint(raw, len(joints))
    if peek is not None:   # what deserialising would give, without building the message (the
        ns, names, points = peek   # checks copy the peeked arrays, views of the message's bytes)
        return _setpoints_from(ns, names, points, joints)
    return setpoints_from_msg(deserialize(raw, JointTrajectory, limit, 'setpoint'), joints)


def receive_command(raw: bytes, n: int) -> tuple[int | None, np.ndarray]:
    """(the state stamp it names or None, data) of a serialized effort command, or InputError when
    it is larger than a command of n joints can be or not deserialisable. Data that are not n
    finite values (the plant rejects them) come from the peek, without deserialising."""
    limit = max_command_bytes(n)
    peek = _peek_command(raw) if len(raw) <= limit else None
    if peek is not None:  # the bytes read as a whole command: no message to build
        return (None if peek[0] is None else label_stamp(peek[0])), np.array(peek[1], dtype=float)
    msg = deserialize(raw, Float64MultiArray, limit, 'effort command')
    return command_stamp(msg), np.asarray(msg.data, dtype=float)


def warm_up(joints: Sequence[str]) -> None:
    """Compute the size limits and run every receive path once, at start-up: the first
    serialisation loads the type support (measured: 103 ms), which the first state must not wait for."""
    n, zeros = len(joints), np.zeros(len(joints))
    receive_joint_state(serialize_message(joint_state_msg(0, joints, zeros, zeros, zeros)), joints)
    receive_setpoints(serialize_message(setpoint_msg(0, joints, Setpoint(0.0, zeros, zeros, zeros))), joints)
    receive_command(serialize_message(command_msg(0, zeros)), n)


def _state_arrays(names: Sequence[str], position: Sequence[float], velocity: Sequence[float],
                  joints: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    idx = _order(names, joints, 'JointState')
    n = len(names)
    q = _finite('JointState.position', position, n)
    qd = _finite('JointState.velocity', velocity, n)
    if idx is not None:
        q, qd = q[idx], qd[idx]
    return q, qd


def joint_state_arrays(msg: JointState, joints: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """(q, qd) in model joint order, or InputError with the reason."""
    return _state_arrays(msg.name, msg.position, msg.velocity, joints)


def joint_state_msg(ns: int, joints: Sequence[str], q: np.ndarray, qd: np.ndarray,
                    effort: np.ndarray) -> JointState:
    msg = JointState()
    msg.header.stamp = ns_stamp(ns)
    msg.name = list(joints)
    msg.position, msg.velocity, msg.effort = q.tolist(), qd.tolist(), effort.tolist()
    return msg


def setpoints_msg(joints: Sequence[str], setpoints: Sequence[tuple[int, Setpoint]]) -> JointTrajectory:
    """Setpoints (stamp ns, Setpoint), stamps increasing, as one JointTrajectory: header.stamp the
    first one's, each point's time_from_start its stamp less that."""
    msg = JointTrajectory()
    t0 = setpoints[0][0]
    msg.header.stamp = ns_stamp(t0)
    msg.joint_names = list(joints)
    for ns, sp in setpoints:
        pt = JointTrajectoryPoint()
        pt.positions, pt.velocities, pt.accelerations = sp.q.tolist(), sp.qd.tolist(), sp.qdd.tolist()
        if sp.effort is not None:
            pt.effort = sp.effort.tolist()
        pt.time_from_start.sec, pt.time_from_start.nanosec = divmod(ns - t0, 1_000_000_000)
        msg.points.append(pt)
    return msg


def setpoint_msg(ns: int, joints: Sequence[str], sp: Setpoint) -> JointTrajectory:
    """One setpoint as a one-point JointTrajectory; header.stamp is the time it is for."""
    return setpoints_msg(joints, [(ns, sp)])


def setpoint_points(msg: Any) -> list[tuple[int, Any]]:
    """[(stamp ns, point)] of a setpoint message (rclpy's or a bag reader's): header.stamp plus
    each point's time_from_start."""
    t0 = stamp_ns(msg.header.stamp)
    return [(t0 + stamp_ns(pt.time_from_start), pt) for pt in msg.points]


#: The points of a ~/controller_state message, in order (control_msgs/JointTrajectoryControllerState's
# fields).
CONTROLLER_STATE_POINTS = ('reference', 'feedback', 'error', 'output')

#: The lifecycle state a successful transition (by label) ends in. A change_state whose reply
#: was lost (rmw_fastrtps drops a reply whose writer has not matched the client's reader yet,
#: seen under CI load) is judged by the node's state instead: a transition cannot be re-sent blindly.
TRANSITION_GOAL = {'configure': 'inactive', 'activate': 'active', 'deactivate': 'inactive',
                   'cleanup': 'unconfigured', 'shutdown': 'finalized'}


def controller_state_msg(ns: int, joints: Sequence[str], ref: Setpoint, q: np.ndarray, qd: np.ndarray,
                         tau: np.ndarray) -> JointTrajectory:
    """The controller's state for the state at stamp ns, as JTC's JointTrajectoryControllerState laid
    out in a trajectory_msgs/JointTrajectory (control_msgs is not available as a wheel): header.stamp the
    state's stamp, joint_names the joints, points = [reference, feedback, error, output]:
    reference positions/velocities/accelerations q_d, qd_d, qdd_d (effort: the feed-forward torque when
    the setpoint carries one); feedback positions/velocities q, qd; error positions/velocities
    q_d - q, qd_d - qd (the sign of ~/tracking_error); output effort the command. Unused fields are empty."""
    msg = JointTrajectory()
    msg.header.stamp = ns_stamp(ns)
    msg.joint_names = list(joints)
    r, f, e, o = (JointTrajectoryPoint() for _ in range(4))
    r.positions, r.velocities, r.accelerations = ref.q.tolist(), ref.qd.tolist(), ref.qdd.tolist()
    if ref.effort is not None:
        r.effort = ref.effort.tolist()
    f.positions, f.velocities = q.tolist(), qd.tolist()
    e.positions, e.velocities = (ref.q - q).tolist(), (ref.qd - qd).tolist()
    o.effort = tau.tolist()
    msg.points = [r, f, e, o]
    return msg


def setpoints_from_msg(msg: JointTrajectory, joints: Sequence[str]) -> list[tuple[int, Setpoint]]:
    """[(stamp ns, Setpoint in model order)] of a setpoint message, or InputError."""
    if not 1 <= len(msg.points) <= MAX_SETPOINT_POINTS:
        raise InputError(_point_count(len(msg.points)))
    points = [(pt.positions, pt.velocities, pt.accelerations, pt.effort, pt.time_from_start.sec,
               pt.time_from_start.nanosec) for pt in msg.points]
    return _setpoints_from(stamp_ns(msg.header.stamp), msg.joint_names, points, joints)


def _point_count(count: int) -> str:
    return f'setpoint message has {count} points; expected 1 to {MAX_SETPOINT_POINTS}'


def _setpoints_from(ns: int, names: Sequence[str], points: Sequence[_Point],
                    joints: Sequence[str]) -> list[tuple[int, Setpoint]]:
    if not 1 <= len(points) <= MAX_SETPOINT_POINTS:
        raise InputError(_point_count(len(points)))
    idx = _order(names, joints, 'setpoint')
    fast = _valid_setpoints(ns, points, len(names), idx)
    # else something is wrong, or the efforts are given for some points only
    return fast if fast is not None else _checked_setpoints(ns, points, len(names), idx)


def _checked_setpoints(ns: int, points: Sequence[_Point], n: int,
                       idx: list[int] | None) -> list[tuple[int, Setpoint]]:
    """The setpoints point by point: the first fault found is the InputError's reason (copies:
    the arrays may be views of the message's bytes)."""
    out = list[tuple[int, Setpoint]]()
    for i, (pos, vel, acc, eff, sec, nanosec) in enumerate(points):
        what = 'setpoint' if len(points) == 1 else f'setpoint point {i}'
        if sec < 0 or nanosec >= 1_000_000_000:
            raise InputError(f'{what}: time_from_start {sec} s {nanosec} ns is negative or not normalised')
        at = ns + sec * 1_000_000_000 + nanosec
        if out and at <= out[-1][0]:
            raise InputError(f'{what}: time_from_start is not after the point before (strictly increasing)')
        q = np.array(_finite(f'{what}.positions', pos, n))
        qd = np.array(_finite(f'{what}.velocities', vel, n))
        qdd = np.array(_finite(f'{what}.accelerations', acc, n))
        effort = np.array(_finite(f'{what}.effort', eff, n)) if len(eff) else None
        if idx is not None:
            q, qd, qdd = q[idx], qd[idx], qdd[idx]
            effort = None if effort is None else effort[idx]
        out.append((at, Setpoint(at / 1e9, q, qd, qdd, effort)))
    return out


def _valid_setpoints(ns: int, points: Sequence[_Point], n: int,
                     idx: list[int] | None) -> list[tuple[int, Setpoint]] | None:
    """The setpoints of a message whose every point is valid, checked a whole array at a time
    (10 points: about a tenth of the point-by-point cost); None if anything is off."""
    if any(sec < 0 or nanosec >= 1_000_000_000 for *_, sec, nanosec in points):
        return None
    ats = [ns + sec * 1_000_000_000 + nanosec for *_, sec, nanosec in points]
    if any(b <= a for a, b in zip(ats, ats[1:], strict=False)):
        return None
    columns = list(zip(*(p[:4] for p in points), strict=True))   # positions, ..., effort
    if any(len(a) != n for c in columns[:3] for a in c):
        return None
    efforts = {len(a) for a in columns[3]}
    if efforts not in ({0}, {n}):
        return None
    k = len(points)
    arrays = [np.array(c, dtype=float).reshape(k, n) for c in columns[:3 if efforts == {0} else 4]]
    if not all(np.isfinite(a).all() for a in arrays):
        return None
    if idx is not None:
        arrays = [a[:, idx] for a in arrays]
    q, qd, qdd, *eff = arrays
    return [(at, Setpoint(at / 1e9, q[i], qd[i], qdd[i], eff[0][i] if eff else None))
            for i, at in enumerate(ats)]


#: A serialized goal larger than this is refused before it is deserialized (rclpy's conversion of
# 100 000 points took 2.2 s, holding the GIL): 500 points with positions, velocities and
# accelerations fit up to 7 joints.
MAX_GOAL_BYTES = 64 * 1024


def goal_tag(raw: bytes) -> str:
    """A serialized goal's ``header.frame_id`` (at most 100 characters; '' if unreadable). Goals
    have no frame; a sender may put a tag there, and the goal's first event echoes it, so that
    the sender tells its own goal's events from the latched ones of earlier goals."""
    try:
        c = _Cdr(raw)
        c.u32(), c.u32()
        return c.string()[:100]
    except _PEEK_ERRORS:
        return ''


def goal_from_raw(raw: bytes, joints: Sequence[str]) -> tuple[int, JointGoal]:
    """goal_from_msg of a serialized JointTrajectory, InputError first if it is over MAX_GOAL_BYTES."""
    if len(raw) > MAX_GOAL_BYTES:
        raise InputError(f'goal is {len(raw)} bytes serialized; at most {MAX_GOAL_BYTES} '
                         f'(and {MAX_GOAL_POINTS} points)')
    try:
        msg = deserialize_message(raw, JointTrajectory)
    except Exception as exc:  # noqa: BLE001 - rclpy raises several kinds for a malformed message
        raise InputError(f'goal does not deserialize: {str(exc)[:100]}') from None
    return goal_from_msg(msg, joints)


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
        points.append(Waypoint(t, np.asarray(pt.positions, dtype=float), opt(pt.velocities),
                               opt(pt.accelerations)))
    try:
        goal = JointGoal.checked([joints.index(n) for n in names], len(joints), points)
    except ValueError as exc:
        raise InputError(f'goal: {exc}') from None
    return stamp_ns(msg.header.stamp), goal


def goal_status_msg(goal: int, state: str, level: bytes, text: str,
                    values: dict[str, Any]) -> DiagnosticStatus:
    """A goal event for scripts: name 'goal', message the state, values goal id, state and `values`."""
    st = DiagnosticStatus(level=level, name='goal', message=f'{state}: {text}'[:2000], hardware_id=str(goal))
    st.values = [KeyValue(key='goal', value=str(int(goal))), KeyValue(key='state', value=state)]
    st.values += [KeyValue(key=k, value=str(v)[:2000]) for k, v in values.items()]
    return st


def goal_event(st: DiagnosticStatus) -> tuple[int, str] | None:
    """(goal id, state) of a goal event (goal_status_msg), or None for any other status."""
    values = {kv.key: kv.value for kv in st.values}
    try:
        return int(values.get('goal', '')), values.get('state', '')
    except ValueError:
        return None


def command_msg(state_ns: int, tau: np.ndarray) -> Float64MultiArray:
    """An effort command that says which state (stamp, ns) it was computed for."""
    n = len(tau)
    msg = Float64MultiArray(data=tau.tolist())
    # the data stay the efforts in joint order: ros2_control's forward command controller takes them as they
    # are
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
    try:
        return feed_hold_stamps(msg)
    except ValueError as exc:
        raise InputError(str(exc)) from None

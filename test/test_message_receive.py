"""The nodes' receive path on serialized messages (nodes/messages.py receive_*): the size check
and the CDR peek reject exactly what the deserialised checks reject, with the same reason, and
take every valid message as deserialising it would. No DDS: bytes from rclpy's serializer."""
from __future__ import annotations

import math
import random

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from robot_control.core.trajectory import Setpoint
from robot_control.ros import messages as m

JOINTS = ['joint1', 'joint2']
VALUES = [0.1, -2.5, 1e300, math.nan, math.inf, 0.0]


def _names(rng: random.Random) -> list[str]:
    pool = [['joint1', 'joint2'], ['joint2', 'joint1'], ['joint1'], ['a', 'b'], ['joint1', 'joint1'],
            ['joint1', 'joint2', 'joint3'], [], ['x' * rng.randrange(0, 9)] * 2, ['jöint1', 'joint2']]
    return list(rng.choice(pool))


def _vals(rng: random.Random, n: int) -> list[float]:
    k = rng.choice([n, n, n, 0, n + 1, max(n - 1, 0)])
    return [rng.choice(VALUES[:2]) if rng.random() < 0.8 else rng.choice(VALUES) for _ in range(k)]


def _state(rng: random.Random, sec_from: int, sec_to: int) -> JointState:
    """A JointState of random names, lengths and values (some of them wrong), stamped in [from, to) s."""
    names = _names(rng)
    msg = JointState(name=names, position=_vals(rng, len(names)), velocity=_vals(rng, len(names)),
                     effort=_vals(rng, len(names)) if rng.random() < 0.5 else [])
    msg.header.frame_id = 'f' * rng.randrange(0, 6)
    msg.header.stamp.sec, msg.header.stamp.nanosec = rng.randrange(sec_from, sec_to), rng.randrange(0, 10**9)
    return msg


def _points(rng: random.Random, n: int) -> list[JointTrajectoryPoint]:
    """Zero to MAX_SETPOINT_POINTS + 1 points of random lengths, values and times (mostly one or a
    few 5 ms apart, some of them wrong: out of order, negative, not normalised)."""
    count = rng.choice([1, 1, 1, 0, 2, 3, 7, m.MAX_SETPOINT_POINTS, m.MAX_SETPOINT_POINTS + 1])
    out, t = [], rng.choice([0, 0, 3_000_000])
    for _ in range(count):
        pt = JointTrajectoryPoint(positions=_vals(rng, n), velocities=_vals(rng, n),
                                  accelerations=_vals(rng, n),
                                  effort=_vals(rng, n) if rng.random() < 0.5 else [])
        pt.time_from_start.sec, pt.time_from_start.nanosec = divmod(t, 1_000_000_000)
        if rng.random() < 0.03:
            pt.time_from_start.sec = rng.choice([-1, -2**31])
        elif rng.random() < 0.03:
            pt.time_from_start.nanosec = rng.choice([10**9, 2**32 - 1])
        out.append(pt)
        t += rng.choice([5_000_000] * 20 + [0, -1, 1])
    return out


def _same_setpoints(new, old) -> bool:  # noqa: ANN001
    """The two outcomes of a setpoint receive agree: the same rejection, or the same setpoints."""
    if new[0] != old[0] or new[0] == 'rejected':
        return new == old
    if [ns for ns, _ in new[1]] != [ns for ns, _ in old[1]]:
        return False
    for (_, a), (_, b) in zip(new[1], old[1], strict=True):
        for f in ('t', 'q', 'qd', 'qdd', 'effort'):
            x, y = getattr(a, f), getattr(b, f)
            if not (x is None and y is None or x is not None and y is not None and np.array_equal(x, y)):
                return False
            assert x is None or isinstance(x, float) or x.flags.writeable
    return True


def _outcome(fn, *args):  # noqa: ANN001, ANN202
    try:
        return 'ok', fn(*args)
    except m.InputError as exc:
        return 'rejected', str(exc)


def _same(a, b) -> bool:  # noqa: ANN001
    if a[0] != b[0]:
        return False
    if a[0] == 'rejected':
        return a[1] == b[1]
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(a[1][1:], b[1][1:], strict=False))


def test_joint_state_receive_matches_deserialised_checks() -> None:
    rng = random.Random(1)
    for _ in range(3000):
        msg = _state(rng, -5, 5)
        raw = serialize_message(msg)
        new = _outcome(m.receive_joint_state, raw, JOINTS)
        old = _outcome(lambda x: (x, *m.joint_state_arrays(x, JOINTS)), msg)
        assert _same(new, old), (msg, new, old)


def test_setpoint_receive_matches_deserialised_checks() -> None:
    rng = random.Random(2)
    outcomes: set[str] = set()
    for _ in range(3000):
        names = _names(rng)
        msg = JointTrajectory(joint_names=names)
        msg.header.stamp.sec = rng.randrange(0, 100)
        msg.points = _points(rng, len(names))
        raw = serialize_message(msg)
        new = _outcome(m.receive_setpoints, raw, JOINTS)
        old = _outcome(m.setpoints_from_msg, msg, JOINTS)
        assert _same_setpoints(new, old), (new, old)
        outcomes.add(new[0] if new[0] == 'ok' else new[1].split(':')[0].split(' of ')[0])
    # every kind of outcome came up: valid messages, and each reason a message is refused
    assert {'ok', 'setpoint', 'setpoint point 1', f'setpoint message has {m.MAX_SETPOINT_POINTS + 1} points; '
            f'expected 1 to {m.MAX_SETPOINT_POINTS}'} <= outcomes, outcomes


def test_command_receive_matches_deserialised_message() -> None:
    rng = random.Random(3)
    for _ in range(3000):
        data = _vals(rng, 2)
        msg = Float64MultiArray(data=data, data_offset=rng.randrange(0, 3))
        labels = rng.choice([[], ['state_stamp_ns=5000000'], ['garbage', 'x'], ['state_stamp_ns='], ['']])
        msg.layout.dim = [MultiArrayDimension(label=lb, size=2, stride=2) for lb in labels]
        stamp, got = m.receive_command(serialize_message(msg), 2)
        assert stamp == m.command_stamp(msg)
        np.testing.assert_array_equal(got, np.asarray(msg.data, dtype=float))


@pytest.mark.parametrize('make', [
    lambda n: JointState(name=[f'j{i}' for i in range(n)]),
    lambda n: JointState(name=JOINTS, position=[0.0] * n, velocity=[0.0, 0.0]),
])
def test_a_huge_state_is_rejected_by_its_size(make) -> None:  # noqa: ANN001
    reason = r'JointState (of \d+ bytes, more than the \d+ bytes|has 100000 joint names for 2 joints$)'
    with pytest.raises(m.InputError, match=reason):
        m.receive_joint_state(serialize_message(make(100_000)), JOINTS)


def test_the_largest_valid_messages_pass_the_size_check() -> None:
    state = JointState(name=JOINTS, position=[1.0, 2.0], velocity=[3.0, 4.0], effort=[5.0, 6.0])
    state.header.frame_id = 'base_link' * 50
    assert m.receive_joint_state(serialize_message(state), JOINTS)[0] == state
    stamp, data = m.receive_command(serialize_message(m.command_msg(2**62, np.array([1.0, 2.0]))), 2)
    assert stamp == 2**62 and data.tolist() == [1.0, 2.0]


def test_valid_setpoints_checked_at_once_are_those_checked_point_by_point() -> None:
    """The whole-array path (_valid_setpoints) gives exactly what the point-by-point checks give
    (values, stamps, joint order, efforts) for valid messages of 1 to MAX_SETPOINT_POINTS points."""
    rng = random.Random(7)
    for _ in range(500):
        k, t0 = rng.randrange(1, m.MAX_SETPOINT_POINTS + 1), rng.randrange(0, 10**12)
        times = sorted(rng.sample(range(0, 10**10), k))
        with_effort = rng.random() < 0.5
        points = [(*(np.array([rng.uniform(-1e3, 1e3) for _ in JOINTS]) for _ in range(3)),
                   np.array([rng.uniform(-1e3, 1e3) for _ in JOINTS]) if with_effort else np.empty(0),
                   *divmod(t, 1_000_000_000)) for t in times]
        idx = rng.choice([None, [1, 0]])
        fast = m._valid_setpoints(t0, points, len(JOINTS), idx)
        assert fast is not None
        assert _same_setpoints(('ok', fast), ('ok', m._checked_setpoints(t0, points, len(JOINTS), idx)))


def test_a_top_up_is_one_message_of_its_setpoints() -> None:
    """setpoints_msg and receive_setpoints: stamps, values and the model's joint order survive;
    the largest message passes the size check, one point more is refused."""
    sps = [(10_000_000_000 + k * 5_000_000, Setpoint(0.0, np.array([k, -k], float), np.array([1.0, 2.0]),
                                                       np.array([3.0, 4.0]), np.array([5.0, 6.0])))
           for k in range(m.MAX_SETPOINT_POINTS + 1)]
    raw = serialize_message(m.setpoints_msg(JOINTS[::-1], sps[:-1]))
    assert len(raw) <= m.max_setpoint_bytes(tuple(JOINTS))
    got = m.receive_setpoints(raw, JOINTS)
    assert [ns for ns, _ in got] == [ns for ns, _ in sps[:-1]]
    assert got[3][1].t == sps[3][0] / 1e9 and got[3][1].q.tolist() == [-3.0, 3.0]   # back in model order
    assert got[3][1].effort.tolist() == [6.0, 5.0]
    with pytest.raises(m.InputError, match=f'has {m.MAX_SETPOINT_POINTS + 1} points; expected 1 to'):
        m.receive_setpoints(serialize_message(m.setpoints_msg(JOINTS, sps)), JOINTS)


def test_bytes_that_are_no_message_are_rejected() -> None:
    raw = serialize_message(JointState(name=JOINTS, position=[1.0, 2.0], velocity=[3.0, 4.0]))
    with pytest.raises(m.InputError, match='cannot be deserialized'):
        m.receive_joint_state(raw[:30], JOINTS)


def test_seconds_duration_carries_a_rounded_up_second() -> None:
    from robot_control.ros.messages import seconds_duration
    assert [(d.sec, d.nanosec) for d in map(seconds_duration, (0.0, 1.2, 0.9999999999, 10.25))] == [
        (0, 0), (1, 200_000_000), (1, 0), (10, 250_000_000)]


def test_state_receive_without_the_message_matches_the_deserialised_one() -> None:
    # receive_state reads the stamp and arrays from the bytes; every outcome (the values, or the
    # rejection and its reason) is receive_joint_state's
    rng = random.Random(4)
    for _ in range(3000):
        msg = _state(rng, -2**31, 2**31)
        raw = serialize_message(msg)
        if rng.random() < 0.1:
            raw = raw[:rng.randrange(len(raw))]
        new = _outcome(m.receive_state, raw, JOINTS)
        old = _outcome(lambda r: (lambda x: (m.stamp_ns(x[0].header.stamp), x[1], x[2]))(
            m.receive_joint_state(r, JOINTS)), raw)
        assert new[0] == old[0], (msg, new, old)
        if new[0] == 'rejected':
            assert new[1] == old[1]
        else:
            assert new[1][0] == old[1][0]
            assert all(np.array_equal(a, b) for a, b in zip(new[1][1:], old[1][1:], strict=True))
            assert new[1][1].flags.writeable


def test_setpoint_receive_without_the_message_matches_the_deserialised_one() -> None:
    # receive_setpoint reads the stamp and the point from the bytes; every outcome is the one of
    # deserialising them (whole stamps, frames, truncated bytes)
    rng = random.Random(6)
    limit = m.max_setpoint_bytes(tuple(JOINTS))

    def deserialised(raw: bytes):  # noqa: ANN202
        return m.setpoints_from_msg(m.deserialize(raw, JointTrajectory, limit, 'setpoint'), JOINTS)
    for _ in range(3000):
        names = _names(rng)
        msg = JointTrajectory(joint_names=names)
        msg.header.frame_id = 'f' * rng.randrange(0, 6)
        msg.header.stamp.sec, msg.header.stamp.nanosec = rng.randrange(-2**31, 2**31), rng.randrange(0, 10**9)
        msg.points = _points(rng, len(names))
        raw = serialize_message(msg)
        if rng.random() < 0.1:
            raw = raw[:rng.randrange(len(raw))]
        new, old = _outcome(m.receive_setpoints, raw, JOINTS), _outcome(deserialised, raw)
        assert _same_setpoints(new, old), (new, old)


def test_command_receive_without_the_message_matches_the_deserialised_one() -> None:
    rng = random.Random(5)
    for _ in range(2000):
        n = rng.choice([1, 2, 3])
        msg = m.command_msg(rng.randrange(0, 2**62), np.array(_vals(rng, n)))
        if rng.random() < 0.2:
            msg.layout.dim = []
        raw = serialize_message(msg)
        stamp, data = m.receive_command(raw, 2)
        assert stamp == m.command_stamp(msg)
        assert np.array_equal(data, np.asarray(msg.data, dtype=float), equal_nan=True)
        assert data.flags.writeable

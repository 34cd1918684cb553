"""Multi-point joint trajectory goals as joint_trajectory_controller (JTC) takes them.

A goal is a list of waypoints (time from start, positions, optional velocities and
accelerations) for a subset of the joints. `JointSpline` interpolates it from a start
state the way JTC's `Trajectory::sample` does: segment 0 runs from the start state to the
first waypoint, segment i from waypoint i-1 to waypoint i, each a quintic where both ends
give velocities and accelerations, a cubic where both give velocities, else linear (JTC's
`interpolate_between_points`). Joints the goal leaves out keep the start position with zero
velocity and acceleration at every waypoint (JTC's `fill_partial_goal`).

One deviation: past the last waypoint JTC keeps sending the last point, velocities
included; here the final position is held with zero velocity and acceleration, as every
trajectory of this package holds its end (a goal must end at rest anyway, see below).

`Plan` is what the trajectory publisher streams: a base trajectory, then goals, each
replacing the rest of the plan from its start. Its time is trajectory time (the feed
hold's `TrajectoryClock` maps state stamps to it), so a feed hold stops a goal too.
"""
from __future__ import annotations

import bisect
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import pairwise

import numpy as np

from robot_control.core.trajectory import Setpoint, Trajectory

__all__ = ['Waypoint', 'JointGoal', 'JointSpline', 'Plan', 'MAX_GOAL_POINTS', 'END_VELOCITY_TOLERANCE']

#: A goal with more waypoints is refused: parsing and knot search stay bounded for a hostile message.
MAX_GOAL_POINTS = 100_000
#: JTC refuses a goal whose last velocities exceed float epsilon (allow_nonzero_velocity_at_trajectory_end
# false).
END_VELOCITY_TOLERANCE = float(np.finfo(np.float32).eps)


@dataclass(frozen=True)
class Waypoint:
    """One knot: t from the goal's start (s); qd/qdd None where the message left them empty."""

    t: float
    q: np.ndarray
    qd: np.ndarray | None = None
    qdd: np.ndarray | None = None


@dataclass(frozen=True)
class JointGoal:
    """A checked goal: `joints` are model indices (any order, a subset), waypoints in that order."""

    joints: tuple[int, ...]
    points: tuple[Waypoint, ...]

    @classmethod
    def checked(cls, joints: Sequence[int], dof: int, points: Sequence[Waypoint]) -> JointGoal:
        """The goal, or ValueError with a one-line reason (JTC's validate_trajectory_msg)."""
        joints = tuple(int(j) for j in joints)
        if not joints:
            raise ValueError('no joint names')
        if len(set(joints)) != len(joints) or not all(0 <= j < dof for j in joints):
            raise ValueError('joint indices must be distinct model joints')
        if not points:
            raise ValueError('no points')
        if len(points) > MAX_GOAL_POINTS:
            raise ValueError(f'{len(points)} points; at most {MAX_GOAL_POINTS}')
        n = len(joints)
        prev = None
        for i, p in enumerate(points):
            if not np.isfinite(p.t) or p.t < 0:
                raise ValueError(f'point {i}: time_from_start {p.t} is negative or not finite')
            if prev is not None and not p.t > prev:
                raise ValueError(f'time_from_start is not strictly increasing: point {i - 1} at {prev:g} s, '
                                 f'point {i} at {p.t:g} s')
            prev = p.t
            for field, v in (('positions', p.q), ('velocities', p.qd), ('accelerations', p.qdd)):
                if v is None:
                    continue
                if np.shape(v) != (n,):
                    raise ValueError(f'point {i}: {len(v)} {field} for {n} joint names')
                if not np.all(np.isfinite(v)):
                    raise ValueError(f'point {i}: {field} contain NaN or inf')
            if p.qdd is not None and p.qd is None:
                # JTC has no interpolation for that case (it outputs zeros): refuse it instead
                raise ValueError(f'point {i}: accelerations without velocities')
        last = points[-1]
        if last.qd is not None and np.any(np.abs(last.qd) > END_VELOCITY_TOLERANCE):
            raise ValueError(f'the last point has nonzero velocities {np.asarray(last.qd).tolist()[:8]}: '
                             'a goal must end at rest')
        return cls(joints, tuple(points))

    @property
    def duration(self) -> float:
        return self.points[-1].t


def _coefficients(T: float, a: Waypoint, b: Waypoint) -> tuple[str, np.ndarray]:
    """(kind, coefficients c[k] of t^k, one row per power) of the segment from a to b over T s (JTC's)."""
    if a.qd is not None and b.qd is not None and a.qdd is not None and b.qdd is not None:
        p0, v0, a0, p1, v1, a1 = a.q, a.qd, a.qdd, b.q, b.qd, b.qdd
        c3 = (-20 * p0 + 20 * p1 - 3 * a0 * T**2 + a1 * T**2 - 12 * v0 * T - 8 * v1 * T) / (2 * T**3)
        c4 = (30 * p0 - 30 * p1 + 3 * a0 * T**2 - 2 * a1 * T**2 + 16 * v0 * T + 14 * v1 * T) / (2 * T**4)
        c5 = (-12 * p0 + 12 * p1 - a0 * T**2 + a1 * T**2 - 6 * v0 * T - 6 * v1 * T) / (2 * T**5)
        return 'quintic', np.array([p0, v0, 0.5 * a0, c3, c4, c5])
    if a.qd is not None and b.qd is not None:
        p0, v0, p1, v1 = a.q, a.qd, b.q, b.qd
        c2 = (-3 * p0 + 3 * p1 - 2 * v0 * T - v1 * T) / T**2
        c3 = (2 * p0 - 2 * p1 + v0 * T + v1 * T) / T**3
        return 'cubic', np.array([p0, v0, c2, c3])
    return 'linear', np.array([a.q, (b.q - a.q) / T])


class JointSpline:
    """A goal interpolated from a start state, local time 0 = the goal's start (a Trajectory)."""

    def __init__(self, start: Setpoint, goal: JointGoal) -> None:
        self.dof = len(start.q)
        idx = list(goal.joints)
        hold = start.q.astype(float)

        def full(v: np.ndarray | None, base: np.ndarray) -> np.ndarray:
            out = base.copy()
            out[idx] = v
            return out

        zero = np.zeros(self.dof)
        knots = [Waypoint(0.0, hold.copy(), np.asarray(start.qd, float).copy(),
                          np.asarray(start.qdd, float).copy())]
        for p in goal.points:
            knots.append(Waypoint(p.t, full(p.q, hold), None if p.qd is None else full(p.qd, zero),
                                  None if p.qdd is None else full(p.qdd, zero)))
        if goal.points[0].t == 0.0:
            knots.pop(0)  # JTC: at or after the first point's time the start state is not used
        self.times = np.array([k.t for k in knots])
        self.final = knots[-1].q
        self.duration = float(self.times[-1])
        self.segments = [_coefficients(float(b.t - a.t), a, b) for a, b in pairwise(knots)]
        self.kinds = [k for k, _ in self.segments]

    def sample(self, t: float) -> Setpoint:
        if not np.isfinite(t):
            raise ValueError('t: must be finite')
        if t >= self.duration or not self.segments:
            z = np.zeros(self.dof)
            return Setpoint(t, self.final.copy(), z, z.copy())
        i = max(0, min(bisect.bisect_right(self.times, t) - 1, len(self.segments) - 1))
        _, c = self.segments[i]
        u = max(t - self.times[i], 0.0)   # before the start: the start state (a plan never samples there)
        powers = u ** np.arange(len(c))
        q = powers @ c
        ks = np.arange(1, len(c))
        qd = (ks * powers[:-1]) @ c[1:]
        qdd = (ks[1:] * ks[:-1] * powers[:-2]) @ c[2:] if len(c) > 2 else np.zeros(self.dof)
        return Setpoint(t, q, qd, qdd)


class Plan:
    """A base trajectory, then goals, each replacing the plan from its start (trajectory time)."""

    def __init__(self, base: Trajectory) -> None:
        self.base = base
        self.dof = base.dof
        self.starts: list[float] = []          # goal start times, increasing
        self.goals: list[Trajectory] = []

    @property
    def duration(self) -> float:
        return self.starts[-1] + self.goals[-1].duration if self.goals else self.base.duration

    def sample(self, tau: float) -> Setpoint:
        i = bisect.bisect_right(self.starts, tau) - 1
        if i < 0:
            # the very object the base returns: streamed cases stay bit-identical
            return self.base.sample(tau)
        sp = self.goals[i].sample(tau - self.starts[i])
        return Setpoint(tau, sp.q, sp.qd, sp.qdd, sp.effort)

    def replace(self, tau: float, goal: Trajectory) -> None:
        """From trajectory time tau on, follow `goal` (its time 0 at tau); later goals are dropped."""
        keep = bisect.bisect_left(self.starts, tau)
        del self.starts[keep:], self.goals[keep:]
        self.starts.append(float(tau))
        self.goals.append(goal)

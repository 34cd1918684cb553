"""Multi-point joint trajectory goals as joint_trajectory_controller (JTC) takes them.

A goal is a list of waypoints (time from start, positions, optional velocities and
accelerations) for a subset of the joints. `JointSpline` interpolates it from a start
state the way JTC's `Trajectory::sample` does: segment 0 runs from the start state to the
first waypoint, segment i from waypoint i-1 to waypoint i, each a quintic where both ends
give velocities and accelerations, a cubic where both give velocities, else linear (JTC's
`interpolate_between_points`). Joints the goal leaves out keep the start position with zero
velocity and acceleration at every waypoint (JTC's `fill_partial_goal`).

Two deviations (docs/trajectory_goals.md): past the last waypoint the final position is held
at rest (JTC keeps sending the last point); and a goal of positions only is not linear, whose
velocity steps computed torque answers with Kv times the step: its knots get monotone cubic
(PCHIP) velocities, zero at the end, and its segments are cubic.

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

from robot_control.core.model import RobotModel
from robot_control.core.trajectory import Setpoint, Trajectory

__all__ = ['Waypoint', 'JointGoal', 'JointSpline', 'Plan', 'MAX_GOAL_POINTS', 'END_VELOCITY_TOLERANCE',
           'MAX_LIMIT_SAMPLES', 'pchip_velocities', 'check_limits', 'GoalRate']

#: A goal with more waypoints is refused: taking it (parse, spline, limit check) stays within a few
# tens of ms on the setpoint stream thread (docs/trajectory_goals.md); 100 000 took 3.3 s and starved it.
MAX_GOAL_POINTS = 500
#: JTC refuses a goal whose last velocities exceed float epsilon (allow_nonzero_velocity_at_trajectory_end
# false).
END_VELOCITY_TOLERANCE = float(np.finfo(np.float32).eps)
#: check_limits samples a goal at most this many times (spread over its duration if it is longer).
MAX_LIMIT_SAMPLES = 20_000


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


def pchip_velocities(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Velocities at the interior knots of positions q (one row per knot) at times t, by the
    monotone cubic rule (Fritsch-Carlson, as PCHIP): the weighted harmonic mean of the secant
    slopes on either side, 0 where they change sign or one is 0. Rows 0 and -1 are zero."""
    h = np.diff(t)[:, None]
    delta = np.diff(q, axis=0) / h
    v = np.zeros_like(q, dtype=float)
    if len(t) > 2:
        d0, d1, h0, h1 = delta[:-1], delta[1:], h[:-1], h[1:]
        w0, w1 = 2 * h1 + h0, h1 + 2 * h0
        same = d0 * d1 > 0
        with np.errstate(divide='ignore', invalid='ignore'):
            mean = (w0 + w1) / (w0 / d0 + w1 / d1)
        v[1:-1] = np.where(same, mean, 0.0)
    return v


def _velocity_continuous(knots: list[Waypoint], v0: np.ndarray) -> list[Waypoint]:
    """Positions-only knots with velocities (not JTC's linear segments): PCHIP's at the interior
    knots, zero at the last, the start state's at the first; the segments are then cubic."""
    v = pchip_velocities(np.array([k.t for k in knots]), np.array([k.q for k in knots]))
    v[0] = v0
    return [Waypoint(k.t, k.q, v[i], k.qdd if i == 0 else None) for i, k in enumerate(knots)]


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
        if all(p.qd is None and p.qdd is None for p in goal.points):
            knots = _velocity_continuous(knots, np.asarray(start.qd, float))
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

    def sample_arrays(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q, qd, qdd (one row per time) at the increasing times ts >= 0, as sample() gives them."""
        ts = np.asarray(ts, float)
        q, qd, qdd = (np.zeros((len(ts), self.dof)) for _ in range(3))
        q[:] = self.final
        # ts increase, so each segment's rows are one slice (a mask per segment was O(segments x samples):
        # 1.2 s for a 2000-point goal)
        m = int(np.searchsorted(ts, self.duration, side='left'))   # rows before the end
        last = max(len(self.segments) - 1, 0)
        seg = np.clip(np.searchsorted(self.times, ts[:m], side='right') - 1, 0, last)
        bounds = np.searchsorted(seg, np.arange(len(self.segments) + 1), side='left')
        for i in np.flatnonzero(np.diff(bounds)):
            c = self.segments[i][1]
            rows = slice(int(bounds[i]), int(bounds[i + 1]))
            u = np.maximum(ts[rows] - self.times[i], 0.0)[:, None]
            k = np.arange(len(c))
            q[rows] = (u ** k) @ c
            qd[rows] = (k[1:] * u ** (k[1:] - 1)) @ c[1:]
            if len(c) > 2:
                qdd[rows] = (k[2:] * k[1:-1] * u ** (k[2:] - 2)) @ c[2:]
        return q, qd, qdd


def check_limits(trajectory: Trajectory, model: RobotModel, dt: float, t_offset: float = 0.0) -> None:
    """ValueError, one line naming the joint, the time (t_offset + t s) and the limit, if the trajectory,
    sampled every dt s over its duration (at most MAX_LIMIT_SAMPLES samples, spread evenly), leaves a
    joint's finite position limits or exceeds its finite positive velocity or effort limit; the torque is
    the feed-forward one, M(q) qdd + C(q, qd) + G(q) + F(qd) (model.inverse_dynamics). For each kind
    (position, velocity, torque, in that order) the worst sample is named."""
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f'dt: must be a positive number of seconds, got {dt}')
    duration = float(trajectory.duration)
    if duration / dt + 2 <= MAX_LIMIT_SAMPLES:
        ts = np.append(np.arange(0.0, duration, dt), duration)
    else:
        ts = np.linspace(0.0, duration, MAX_LIMIT_SAMPLES)
    arrays = getattr(trajectory, 'sample_arrays', None)
    if arrays is not None:
        q, qd, qdd = arrays(ts)
    else:
        sps = [trajectory.sample(float(t)) for t in ts]
        q, qd, qdd = (np.array([getattr(sp, f) for sp in sps]) for f in ('q', 'qd', 'qdd'))
    names = model.joint_names

    def where(excess: np.ndarray) -> tuple[int, int] | None:
        """(sample, joint) of the largest positive excess, None if none is positive."""
        if not np.any(excess > 0):
            return None
        k, j = np.unravel_index(int(np.argmax(excess)), excess.shape)
        return int(k), int(j)

    def at(k: int, j: int) -> str:
        return f'{names[j]} at t={t_offset + ts[k]:.3f} s'

    def over(values: np.ndarray, limits: np.ndarray, name: str, limit: str, unit: str) -> None:
        checked = np.isfinite(limits) & (limits > 0)
        hit = where(np.where(checked, np.abs(values) - np.where(checked, limits, 0.0), 0.0))
        if hit is not None:
            k, j = hit
            raise ValueError(f'{at(k, j)}: {name} {values[k, j]:.4g}{unit} exceeds its {limit} '
                             f'{limits[j]:g}{unit}')

    lo, hi = model.position_lower, model.position_upper
    with np.errstate(invalid='ignore'):
        beyond = np.where(np.isfinite(lo), lo - q, 0.0), np.where(np.isfinite(hi), q - hi, 0.0)
    hit = where(np.maximum(*beyond))
    if hit is not None:
        k, j = hit
        raise ValueError(f'{at(k, j)}: position {q[k, j]:.4g} is outside its limits [{lo[j]:g}, {hi[j]:g}]')
    over(qd, model.velocity_limits, 'velocity', 'velocity limit', '')
    effort = model.effort_limits
    if np.any(np.isfinite(effort) & (effort > 0)):
        tau = model.inverse_dynamics_rows(q, qd, qdd)
        over(tau, effort, 'feed-forward torque', 'effort limit', ' N m')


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


class GoalRate:
    """At most one goal taken per `min_period` s of state time: a goal sooner is refused (a reason)."""

    def __init__(self, min_period: float) -> None:
        if not (np.isfinite(min_period) and min_period >= 0):
            raise ValueError(f'goal_min_period: must be >= 0 s, got {min_period}')
        self.min_ns = int(round(min_period * 1e9))
        self.last_ns: int | None = None

    def take(self, now_ns: int) -> str | None:
        """None if a goal arriving at state time now_ns may be taken (its period starts), else why not."""
        if self.last_ns is not None and now_ns - self.last_ns < self.min_ns:
            return (f'goal arrived {(now_ns - self.last_ns) / 1e9:.3f} s after the previous one; '
                    f'at most one per goal_min_period {self.min_ns / 1e9:g} s')
        self.last_ns = now_ns
        return None

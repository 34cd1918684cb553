"""Desired trajectories q_d(t), qd_d(t), qdd_d(t): joint-space and Cartesian straight lines.

Every trajectory is stateless: sample(t) depends on t only, so the trajectory publisher
and the offline simulator produce the same numbers for the same t. Past the end, a
trajectory holds its final point with zero velocity and acceleration.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol, cast

import numpy as np
from numpy.typing import ArrayLike

from robot_control.core.model import RobotModel
from robot_control.core.validation import ConfigError

__all__ = ['Setpoint', 'Trajectory', 'TimeScaling', 'cubic', 'quintic', 'JointViaPoints',
           'CartesianViaPoints', 'PlanarTwoLinkIK', 'DampedLeastSquaresIK', 'TrajectoryClock']


@dataclass(frozen=True)
class Setpoint:
    """The desired state at time t; `effort` is an optional feed-forward torque."""

    t: float
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    effort: np.ndarray | None = None


class Trajectory(Protocol):
    dof: int
    duration: float

    def sample(self, t: float) -> Setpoint: ...


@dataclass(frozen=True)
class TimeScaling:
    """s(tau) on [0, 1] with s(0) = 0, s(1) = 1 and zero end velocities."""

    name: str
    s: Callable[[float], tuple[float, float, float]]


def _cubic(u: float) -> tuple[float, float, float]:
    return 3 * u**2 - 2 * u**3, 6 * u - 6 * u**2, 6 - 12 * u


def _quintic(u: float) -> tuple[float, float, float]:
    return (10 * u**3 - 15 * u**4 + 6 * u**5, 30 * u**2 - 60 * u**3 + 30 * u**4,
            60 * u - 180 * u**2 + 120 * u**3)


cubic = TimeScaling('cubic', _cubic)
quintic = TimeScaling('quintic', _quintic)
TIME_SCALINGS = {'cubic': cubic, 'quintic': quintic}


class _Segments:
    """Straight segments between points, each with its own duration and a time scaling."""

    def __init__(self, points: ArrayLike, durations: Sequence[float] | np.ndarray, scaling: TimeScaling,
                 what: str) -> None:
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or len(pts) < 2:
            raise ConfigError(f'{what}: need at least two points of equal length')
        if not np.all(np.isfinite(pts)):
            raise ConfigError(f'{what}: points contain NaN or inf')
        durs = np.asarray(durations, dtype=float)
        if durs.shape != (len(pts) - 1,) or not np.all(np.isfinite(durs)) or np.any(durs <= 0):
            raise ConfigError(f'{what}: need {len(pts) - 1} positive segment durations, '
                              f'got {list(durations)}')
        self.points, self.durations, self.scaling = pts, durs, scaling
        self.starts = np.concatenate([[0.0], np.cumsum(durs)])
        self.duration = float(self.starts[-1])

    def segment(self, t: float) -> int | None:
        """The segment that holds t, or None past the end (the final point is held)."""
        if not np.isfinite(t):
            raise ValueError('t: must be finite')
        if t >= self.duration:
            return None
        return min(int(np.searchsorted(self.starts, max(t, 0.0), side='right')) - 1, len(self.durations) - 1)

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        k = self.segment(t)
        if k is None:
            z = np.zeros_like(self.points[-1])
            return self.points[-1].copy(), z, z.copy()
        return self.sample_in_segment(max(t, 0.0), k)

    def sample_in_segment(self, t: float, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Segment k's polynomial at t, also a little outside the segment (for differences)."""
        T = self.durations[k]
        s, sd, sdd = self.scaling.s((t - self.starts[k]) / T)
        delta = self.points[k + 1] - self.points[k]
        return self.points[k] + delta * s, delta * (sd / T), delta * (sdd / T**2)


class JointViaPoints:
    """Joint-space point-to-point motion through via points, stopping at each."""

    def __init__(self, points: ArrayLike, durations: Sequence[float] | np.ndarray,
                 scaling: TimeScaling = cubic) -> None:
        self._seg = _Segments(points, durations, scaling, 'trajectory')
        self.dof = self._seg.points.shape[1]
        self.duration = self._seg.duration

    def sample(self, t: float) -> Setpoint:
        q, qd, qdd = self._seg.sample(t)
        return Setpoint(t, q, qd, qdd)


class PlanarTwoLinkIK:
    """Closed-form inverse kinematics of a planar 2R arm in the x-y plane.

    `elbow` +1 or -1 picks the branch (sign of q2). Lengths come from the model.
    """

    def __init__(self, l1: float, l2: float, elbow: int = 1) -> None:
        if elbow not in (1, -1):
            raise ConfigError(f'trajectory.elbow: must be +1 or -1, got {elbow!r}')
        self.l1, self.l2, self.elbow = l1, l2, int(elbow)

    @classmethod
    def for_model(cls, model: RobotModel, elbow: int = 1) -> PlanarTwoLinkIK:
        d = model.description
        if d is None or model.dof != 2 or d.tip is None or any(j.type != 'revolute' for j in d.joints):
            raise ConfigError('trajectory.ik: planar_2r needs a two-revolute-joint YAML model with a tip')
        if not all(np.allclose(j.axis, [0, 0, 1]) for j in d.joints):
            raise ConfigError('trajectory.ik: planar_2r needs both joint axes along +z')
        return cls(float(np.linalg.norm(d.joints[1].origin[:2])), float(np.linalg.norm(d.tip[:2])), elbow)

    def solve(self, x: np.ndarray) -> np.ndarray:
        px, py = float(x[0]), float(x[1])
        c2 = (px * px + py * py - self.l1**2 - self.l2**2) / (2 * self.l1 * self.l2)
        if abs(c2) > 1:
            raise ValueError(f'point ({px}, {py}) is out of reach')
        q2 = self.elbow * np.arccos(c2)
        q1 = np.arctan2(py, px) - np.arctan2(self.l2 * np.sin(q2), self.l1 + self.l2 * np.cos(q2))
        return np.array([q1, q2])


class DampedLeastSquaresIK:
    """Position IK for a general chain: damped least squares from a fixed seed (stateless)."""

    def __init__(self, model: RobotModel, axes: Sequence[int], seed: ArrayLike,
                 damping: float = 1e-6, tol: float = 1e-12, max_iter: int = 200) -> None:
        self.model, self.axes = model, list(axes)
        self.seed = np.asarray(seed, dtype=float)
        self.damping, self.tol, self.max_iter = damping, tol, max_iter

    def solve(self, x: np.ndarray) -> np.ndarray:
        q = self.seed.copy()
        polish = 2  # Newton steps past tol: q(x) is then smooth to rounding, for differences in t
        for _ in range(self.max_iter):
            err = x - self.model.tip_position(q)[self.axes]
            if np.linalg.norm(err) < self.tol:
                if polish == 0:
                    return q
                polish -= 1
            J = self.model.jacobian(q)[self.axes]
            q = q + J.T @ np.linalg.solve(J @ J.T + self.damping * np.eye(len(self.axes)), err)
        raise ValueError(f'IK did not converge for {x} (residual {np.linalg.norm(err):.3g})')


class CartesianViaPoints:
    """Straight tip lines through via points with a time scaling, mapped to joints by IK.

    qd_d = J^-1 xd and qdd_d = J^-1 (xdd - Jdot qd_d), on the task axes (e.g. x, y).
    """

    def __init__(self, model: RobotModel, points: ArrayLike, durations: Sequence[float] | np.ndarray,
                 ik: PlanarTwoLinkIK | DampedLeastSquaresIK, axes: Sequence[int] = (0, 1),
                 scaling: TimeScaling = cubic) -> None:
        if not model.has_tip:
            raise ConfigError('trajectory: a Cartesian trajectory needs a model with a tip')
        self._seg = _Segments(points, durations, scaling, 'trajectory')
        self.axes = list(axes)
        if self._seg.points.shape[1] != len(self.axes):
            raise ConfigError(f'trajectory: points have {self._seg.points.shape[1]} coordinates '
                              f'but the task has {len(self.axes)} axes')
        self.model, self.ik = model, ik
        self.dof, self.duration = model.dof, self._seg.duration

    def cartesian(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """x_d, xd_d, xdd_d on the task axes."""
        return self._seg.sample(t)

    def sample(self, t: float) -> Setpoint:
        x, xd, xdd = self._seg.sample(t)
        q = self.ik.solve(x)
        J = self.model.jacobian(q)[self.axes]
        qd = solve_task(J, xd)
        k = self._seg.segment(t)
        redundant = J.shape[0] < J.shape[1]
        if redundant and k is not None:
            # J^+ xd is only the task part; the null-space motion is whatever the IK map does
            # along the path: take it from central differences on the same segment's polynomial.
            h, tt = self.NULL_SPACE_STEP, max(t, 0.0)
            qm = self.ik.solve(self._seg.sample_in_segment(tt - h, k)[0])
            qp = self.ik.solve(self._seg.sample_in_segment(tt + h, k)[0])
            null = np.eye(self.dof) - np.linalg.pinv(J) @ J
            qd = qd + null @ ((qp - qm) / (2 * h))
        qdd = solve_task(J, xdd - self.model.jacobian_dot_qd(q, qd)[self.axes])
        if redundant and k is not None:
            qdd = qdd + null @ ((qp - 2 * q + qm) / h**2)
        return Setpoint(t, q, qd, qdd)

    NULL_SPACE_STEP = 1e-4  # s: truncation ~h^2, rounding ~eps/h^2, both near 1e-8


def matvec(A: np.ndarray, x: np.ndarray) -> np.ndarray:
    """A x for a matrix or a stack of matrices and a vector or a stack of vectors (`A @ x`
    would read a stack of vectors as one matrix)."""
    return cast(np.ndarray, (A @ x[..., None])[..., 0])


def solve_task(J: np.ndarray, v: np.ndarray) -> np.ndarray:
    """J^-1 v for a square task Jacobian, the minimum-norm solution otherwise (either may be a stack)."""
    if J.shape[-2] == J.shape[-1]:
        return np.linalg.solve(J, v[..., None])[..., 0]
    if J.ndim == 2 and v.ndim == 1:
        return cast(np.ndarray, np.linalg.lstsq(J, v, rcond=None)[0])
    return matvec(np.linalg.pinv(J), v)


class TrajectoryClock:
    """Trajectory time tau(s) for state stamps s (ns): a start hold, feed holds and resumes.

    While held, tau stands still (rate 0) and the setpoint is the path point with zero
    velocity and acceleration: consistent with an arm at rest. A resume ramps the rate
    back from 0 to 1 along the path with a smoothstep over `ramp` seconds, so the
    reference velocity has no step (a step would be Kv qd_d of torque at once). The
    start needs no ramp: every trajectory here starts at rest.
    """

    def __init__(self, t0_ns: int, start_delay_ns: int = 0, ramp: float = 0.5) -> None:
        if start_delay_ns < 0 or not ramp > 0:
            raise ValueError('start_delay_ns must be >= 0 and ramp > 0')
        self.ramp = float(ramp)
        # pieces: (start stamp ns, tau at start, kind) with kind 'run', 'hold' or 'ramp'
        self.pieces: list[tuple[int, float, str]] = []
        if start_delay_ns:
            self.pieces.append((t0_ns, 0.0, 'hold'))
        self.pieces.append((t0_ns + start_delay_ns, 0.0, 'run'))
        self.t0_ns = t0_ns

    @property
    def held(self) -> bool:
        return self.pieces[-1][2] == 'hold'

    def at(self, s_ns: int) -> tuple[float, float, float]:
        """(tau, rate dtau/ds, its derivative) at stamp s_ns."""
        piece = self.pieces[0]
        for p in self.pieces:
            if p[0] <= s_ns:
                piece = p
            else:
                break
        start, tau0, kind = piece
        if s_ns < start or kind == 'hold':
            return tau0, 0.0, 0.0
        dt = (s_ns - start) / 1e9
        if kind == 'run':
            return dt + tau0, 1.0, 0.0
        D = self.ramp
        if dt >= D:
            return tau0 + D / 2 + (dt - D), 1.0, 0.0
        u = dt / D
        return tau0 + D * (u**3 - u**4 / 2), 3 * u**2 - 2 * u**3, (6 * u - 6 * u**2) / D

    #: Pieces that ended this long before a hold or resume are forgotten: nothing asks for
    #: setpoints that old, and a node that runs for days would keep two pieces per feed hold.
    KEEP_NS = 60_000_000_000

    def _truncate(self, s_ns: int) -> float:
        tau = self.at(s_ns)[0]
        self.pieces = [p for p in self.pieces if p[0] < s_ns] or self.pieces[:1]
        while len(self.pieces) > 1 and self.pieces[1][0] < s_ns - self.KEEP_NS:
            del self.pieces[0]
        return tau

    def hold(self, s_ns: int) -> None:
        """Stand still from stamp s_ns on (a feed hold)."""
        if self.held and self.pieces[-1][0] <= s_ns:
            return
        tau = self._truncate(s_ns)
        self.pieces.append((s_ns, tau, 'hold'))

    def resume(self, s_ns: int) -> None:
        """Ramp back to full rate from stamp s_ns on."""
        if not self.held:
            return
        tau = self._truncate(s_ns)
        self.pieces.append((s_ns, tau, 'ramp'))

    def sample(self, trajectory: Trajectory, s_ns: int) -> Setpoint:
        """The setpoint for stamp s_ns: qd = q'(tau) r, qdd = q''(tau) r^2 + q'(tau) r'."""
        tau, r, rd = self.at(s_ns)
        sp = trajectory.sample(tau)
        if r == 1.0 and rd == 0.0:
            return sp  # unchanged numbers: a lockstep run stays equal to the offline one
        return Setpoint(sp.t, sp.q, sp.qd * r, sp.qdd * r * r + sp.qd * rd)

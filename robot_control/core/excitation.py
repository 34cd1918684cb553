"""An excitation trajectory for identification: a finite Fourier series per joint (Swevers et al. 1997).

q_j(t) = q0_j + c_j + sum_l a_jl / (w l) sin(w l t) - b_jl / (w l) cos(w l t), w = 2 pi / duration,
so the motion is periodic over the run. sum_l a_jl = 0 and sum_l l b_jl = 0 make it start and
end at rest (qd = qdd = 0), and c_j puts its start at q0. Among `candidates` seeded draws of
the coefficients, scaled into the position, velocity and effort limits, the one whose
base-parameter regressor is best conditioned is kept; its condition number is reported.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from robot_control.core.model import RobotModel
from robot_control.core.trajectory import Setpoint
from robot_control.core.validation import as_vector

__all__ = ['FourierExcitation', 'excitation_for']


class FourierExcitation:
    """The series with coefficients a, b (joints x harmonics) about q0 over `duration` seconds."""

    def __init__(self, q0: Any, a: Any, b: Any, duration: float) -> None:
        self.a, self.b = np.array(a, float), np.array(b, float)
        if self.a.ndim != 2 or self.a.shape != self.b.shape:
            raise ValueError(f'excitation: a and b must be joints x harmonics, got {self.a.shape}, '
                             f'{self.b.shape}')
        self.dof, harmonics = self.a.shape
        self.q0 = as_vector('q0', q0, self.dof).copy()
        if not (np.isfinite(duration) and duration > 0):
            raise ValueError(f'excitation: duration must be > 0, got {duration}')
        self.duration = float(duration)
        self._wl = 2.0 * np.pi / self.duration * np.arange(1, harmonics + 1)
        self._c = np.sum(self.b / self._wl, axis=1)
        self.condition = float('nan')   # set by excitation_for

    def sample(self, t: float) -> Setpoint:
        t = min(max(float(t), 0.0), self.duration)
        s, c = np.sin(self._wl * t), np.cos(self._wl * t)
        q = self.q0 + self._c + (self.a / self._wl) @ s - (self.b / self._wl) @ c
        qd = self.a @ c + self.b @ s
        qdd = (self.b * self._wl) @ c - (self.a * self._wl) @ s
        return Setpoint(t, q, qd, qdd)


def _at_rest(x: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """x (joints x harmonics) projected so that each row's weighted sum is 0."""
    return x - np.outer(x @ weights, weights) / float(weights @ weights)


def _limits_scale(model: RobotModel, traj: FourierExcitation, grid: np.ndarray, max_velocity: float) -> float:
    """The largest factor <= 1 on the coefficients that keeps the motion within the limits."""
    samples = [traj.sample(t) for t in grid]
    q = np.array([s.q for s in samples]) - traj.q0
    qd = np.array([s.qd for s in samples])
    vmax = np.where(np.isfinite(model.velocity_limits), model.velocity_limits, max_velocity)
    # 0.95: the peak between the grid's instants is higher than at them (by ~1 % at 20 samples a period)
    scale = min(1.0, 0.95 * float(np.min(vmax / np.maximum(np.max(np.abs(qd), axis=0), 1e-12))))
    lo, hi = model.position_lower - traj.q0, model.position_upper - traj.q0
    for j in range(traj.dof):   # the swing about q0 scales with the coefficients
        top, bottom = float(np.max(q[:, j])), float(np.min(q[:, j]))
        if top > 0 and np.isfinite(hi[j]):
            scale = min(scale, 0.95 * hi[j] / top)
        if bottom < 0 and np.isfinite(lo[j]):
            scale = min(scale, 0.95 * lo[j] / bottom)
    return max(scale, 0.0)


def excitation_for(model: RobotModel, q0: Any, duration: float, harmonics: int = 5, seed: int = 0,
                   candidates: int = 20, max_velocity: float = 1.5, effort_fraction: float = 0.8,
                   samples: int = 100) -> FourierExcitation:
    """The best-conditioned of `candidates` seeded excitations about q0, within the model's
    limits: positions (URDF), velocities (URDF, else `max_velocity` rad/s) and efforts
    (`effort_fraction` of each limit, checked by inverse dynamics on `samples` instants)."""
    from robot_control.core.identification import regressor_condition, stack_regressor
    if harmonics < 1 or candidates < 1:
        raise ValueError(f'excitation: harmonics and candidates must be >= 1, got {harmonics}, {candidates}')
    rng = np.random.default_rng(seed)
    n, grid = model.dof, np.linspace(0.0, duration, samples)
    ones, ls = np.ones(harmonics), np.arange(1, harmonics + 1, dtype=float)
    best: FourierExcitation | None = None
    for _ in range(candidates):
        a = _at_rest(rng.uniform(-1.0, 1.0, (n, harmonics)), ones)
        b = _at_rest(rng.uniform(-1.0, 1.0, (n, harmonics)), ls)
        traj = FourierExcitation(q0, a, b, duration)
        k = _limits_scale(model, traj, grid, max_velocity)
        traj = FourierExcitation(q0, k * a, k * b, duration)
        for _ in range(30):   # effort: torque grows faster than linearly with the swing
            sp = [traj.sample(t) for t in grid]
            tau = np.array([model.inverse_dynamics(s.q, s.qd, s.qdd) for s in sp])
            worst = float(np.max(np.abs(tau) / (effort_fraction * model.effort_limits)))
            if worst <= 1.0:
                break
            traj = FourierExcitation(q0, 0.9 * traj.a, 0.9 * traj.b, duration)
        else:
            continue
        W = stack_regressor(model, np.array([s.q for s in sp]), np.array([s.qd for s in sp]),
                            np.array([s.qdd for s in sp]))
        traj.condition = regressor_condition(W)
        if best is None or traj.condition < best.condition:
            best = traj
    if best is None:
        raise ValueError('excitation: no candidate stays within the effort limits; lower max_velocity')
    return best

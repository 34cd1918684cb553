"""The simulated plant: the true model integrated by RK4 with the torque held over a step."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from robot_control.model import RobotModel
from robot_control.validation import as_vector

__all__ = ['PlantState', 'Plant', 'rk4']


@dataclass(frozen=True)
class PlantState:
    q: np.ndarray
    qd: np.ndarray


def rk4(f: Callable[[np.ndarray], np.ndarray], x: np.ndarray, dt: float, substeps: int) -> np.ndarray:
    """`substeps` classical RK4 steps of x' = f(x) over dt (x may be a batch of states, one per row)."""
    h = dt / substeps
    half, sixth = 0.5 * h, h / 6.0
    for _ in range(substeps):
        k1 = f(x)
        k2 = f(x + half * k1)
        k3 = f(x + half * k2)
        k4 = f(x + h * k3)
        x = x + sixth * (k1 + 2.0 * (k2 + k3) + k4)
    return x


class Plant:
    """RK4 on qdd = M^-1 (tau - C - G - F) with `substeps` steps per control period.

    Efforts beyond the plant's limits are clipped (the actuator saturates); `applied`
    holds the effort actually applied in the last step.
    """

    def __init__(self, model: RobotModel, q0: Any, qd0: Any | None = None, substeps: int = 10,
                 effort_limits: np.ndarray | None = None) -> None:
        if not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f'substeps: must be an integer >= 1, got {substeps!r}')
        self.model, self.substeps = model, substeps
        n = model.dof
        self.q = as_vector('q0', q0, n).copy()
        self.qd = np.zeros(n) if qd0 is None else as_vector('qd0', qd0, n).copy()
        self.effort_limits = model.effort_limits if effort_limits is None else np.asarray(effort_limits, float)
        self.applied = np.zeros(n)
        # steps that ended beyond the model's position / velocity limits (not enforced: counted)
        self.position_limit_steps = 0
        self.velocity_limit_steps = 0
        self._lo, self._hi, self._vmax = model.position_lower, model.position_upper, model.velocity_limits
        self._check_limits = bool(np.any(np.isfinite(np.concatenate([self._lo, self._hi, self._vmax]))))

    @property
    def state(self) -> PlantState:
        return PlantState(self.q.copy(), self.qd.copy())

    def step(self, tau: Any, dt: float) -> PlantState:
        """Advance dt seconds with tau held; rejects wrong-length or non-finite tau."""
        tau = np.clip(as_vector('tau', tau, self.model.dof), -self.effort_limits, self.effort_limits)
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f'dt: must be > 0, got {dt}')
        self.applied = tau
        fd = self.model.forward_dynamics_unchecked  # inputs checked above
        n = self.model.dof
        concat = np.concatenate

        def f(x: np.ndarray) -> np.ndarray:  # x = [q, qd] -> x' = [qd, qdd]
            return concat((x[n:], fd(x[:n], x[n:], tau)))

        # one stacked state: half the small-array operations of separate q and qd (this
        # step is on the lockstep loop's critical path)
        x = rk4(f, concat((self.q, self.qd)), dt, self.substeps)
        if not np.all(np.isfinite(x)):
            raise FloatingPointError('plant state became non-finite; step not taken')
        self.q, self.qd = x[:n].copy(), x[n:].copy()
        if self._check_limits:
            self.position_limit_steps += bool(np.any((self.q < self._lo) | (self.q > self._hi)))
            self.velocity_limit_steps += bool(np.any(np.abs(self.qd) > self._vmax))
        return self.state

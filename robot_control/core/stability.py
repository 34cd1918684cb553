"""The sampled stability limit of the partitioned servo loop, per joint (or task axis).

With alpha = M_hat the closed loop is e'' = -r (Kv e' + Kp e), where r = M_hat / M is the
model's mass ratio, and the command is held over each period dt (zero-order hold). One period
maps (e, e') by A = [[1 - r Kp dt^2/2, dt - r Kv dt^2/2], [-r Kp dt, 1 - r Kv dt]]; the loop is
stable when A's spectral radius is below 1, by Jury's test when r Kv dt < 2 and Kp dt < 2 Kv
(the second binds only for light damping, w dt > 4 zeta). The
lecture's 2R at 200 Hz sits at Kv dt = 1.7, so a 10 % mass error gives 1.87 and 20 % gives 2.04,
which diverges (docs/safety.md). Checked at start-up and for every live set.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ['SAMPLED_LIMIT', 'Margin', 'spectral_radius', 'margins']

#: r Kv dt at which the held double integrator loses stability.
SAMPLED_LIMIT = 2.0


def spectral_radius(kp: np.ndarray, kv: np.ndarray, dt: float, ratio: float = 1.0) -> np.ndarray:
    """The spectral radius of one held period of e'' = -ratio (kv e' + kp e), per element."""
    a, b = ratio * np.asarray(kp, dtype=float), ratio * np.asarray(kv, dtype=float)
    # A = [[1 - a dt^2/2, dt - b dt^2/2], [-a dt, 1 - b dt]]: eigenvalues from trace and determinant
    tr = 2.0 - a * dt * dt / 2.0 - b * dt
    det = (1.0 - a * dt * dt / 2.0) * (1.0 - b * dt) + a * dt * (dt - b * dt * dt / 2.0)
    disc = np.sqrt((tr * tr / 4.0 - det).astype(complex))
    radius = np.maximum(np.abs(tr / 2.0 + disc), np.abs(tr / 2.0 - disc))
    return np.asarray(radius, dtype=float)


@dataclass(frozen=True)
class Margin:
    """One element's loop: r Kv dt and the spectral radius of one period (stable below 1)."""

    index: int
    kv_dt: float
    radius: float

    @property
    def stable(self) -> bool:
        return self.radius < 1.0


def margins(kp: np.ndarray, kv: np.ndarray, dt: float, ratio: float = 1.0) -> list[Margin]:
    """Every element's margin, in order."""
    radius = spectral_radius(kp, kv, dt, ratio)
    kv_dt = ratio * np.asarray(kv, dtype=float) * dt
    return [Margin(i, float(kv_dt[i]), float(radius[i])) for i in range(len(radius))]

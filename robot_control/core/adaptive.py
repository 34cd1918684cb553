"""Adaptive computed torque (Slotine and Li 1987): the model's parameters learnt while it runs.

With e = q - q_d (the sign Slotine and Li use), qr' = qd_d - Lambda e and s = q' - qr':

    tau = Y(q, q', qr', qr'') theta_hat - K_D s,     theta_hat' = -Gamma Y^T s

Y theta = M(q) qr'' + C(q, q') qr' + G(q) + F(q'), with C built from Christoffel symbols, so
that M' - 2C is skew and the estimate error stays bounded (passivity). C(q, q') qr' is the
symmetric bilinear form b(q', qr') whose diagonal b(v, v) is Pinocchio's velocity term; it is
taken by polarisation (RobotModel.passive_regressor). Lambda and K_D = k M_hat(q) come
from the law's Kp and Kv: Lambda + k = Kv and Lambda k = Kp, so with the exact model the error
dynamics are computed torque's (or Lambda is given, and k = Kv - Lambda). Each update is
projected onto the physically consistent set: every body's pseudo-inertia's eigenvalues kept
at or above a floor, friction at or above 0.
"""
from __future__ import annotations

from typing import cast

import numpy as np

from robot_control.core.laws import ControlLaw, Gains
from robot_control.core.model import RobotModel
from robot_control.core.trajectory import Setpoint

__all__ = ['AdaptiveComputedTorque', 'adaptive_regressor', 'split_gains', 'project_consistent',
           'pseudo_inertias']


def split_gains(gains: Gains) -> tuple[np.ndarray, np.ndarray]:
    """(Lambda, k) per joint with Lambda + k = Kv and Lambda k = Kp (the real roots when
    Kv^2 >= 4 Kp, that is damping ratio >= 1; else both Kv / 2)."""
    disc = gains.kv ** 2 - 4.0 * gains.kp
    root = np.sqrt(np.maximum(disc, 0.0))
    return 0.5 * (gains.kv - root), 0.5 * (gains.kv + root)


def adaptive_regressor(model: RobotModel, q: np.ndarray, qd: np.ndarray, qr_d: np.ndarray,
                       qr_dd: np.ndarray) -> np.ndarray:
    """Y(q, q', qr', qr''): Y theta = M qr'' + C(q, q') qr' + G + F(q'), n x 12 n."""
    n = model.dof
    out = np.zeros((n, 12 * n))
    out[:, :10 * n] = model.passive_regressor(q, qd, qr_d, qr_dd)   # unchecked: the law checked
    idx = np.arange(n)
    out[idx, 10 * n + idx] = qd
    out[idx, 11 * n + idx] = np.tanh(qd / model.friction_smoothing)
    return out


def _pseudo_inertia_map() -> np.ndarray:
    """P, 16 x 10: the flattened pseudo-inertia [[tr(I)/2 1 - I, h], [h^T, m]] of a body is P theta_b
    (theta_b: m, h = m c, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz about the joint frame's origin)."""
    P = np.zeros((4, 4, 10))
    P[3, 3, 0] = 1.0
    for a in range(3):
        P[a, 3, 1 + a] = P[3, a, 1 + a] = 1.0
    diag = {0: 4, 1: 6, 2: 9}                      # I_xx, I_yy, I_zz
    off = {(0, 1): 5, (0, 2): 7, (1, 2): 8}        # I_xy, I_xz, I_yz
    for a in range(3):
        for k in diag.values():
            P[a, a, k] += 0.5
        P[a, a, diag[a]] -= 1.0
    for (a, b), k in off.items():
        P[a, b, k] = P[b, a, k] = -1.0
    return P.reshape(16, 10)


_P = _pseudo_inertia_map()
_P_INV = np.linalg.pinv(_P)


def pseudo_inertias(theta: np.ndarray, dof: int) -> np.ndarray:
    """Each body's 4 x 4 pseudo-inertia, stacked (dof, 4, 4): linear in theta."""
    return cast(np.ndarray, (theta[:10 * dof].reshape(dof, 10) @ _P.T).reshape(dof, 4, 4))


def project_consistent(theta: np.ndarray, dof: int, floors: np.ndarray,
                       floor_eye: np.ndarray | None = None) -> np.ndarray:
    """theta with each body's pseudo-inertia eigenvalues raised to at least its floor (the
    nearest such matrix in the Frobenius norm) and the friction raised to at least 0."""
    J = pseudo_inertias(theta, dof)
    out = theta.copy()
    out[10 * dof:] = np.maximum(out[10 * dof:], 0.0)
    try:   # the common case, cheap: every J - floor 1 positive definite
        np.linalg.cholesky(J - (floors[:, None, None] * np.eye(4) if floor_eye is None else floor_eye))
        return out
    except np.linalg.LinAlgError:
        pass
    w, V = np.linalg.eigh(J)
    for i in np.flatnonzero(w[:, 0] < floors):
        Jp = (V[i] * np.maximum(w[i], floors[i])) @ V[i].T
        out[10 * i:10 * i + 10] = _P_INV @ Jp.reshape(16)
    return out


class AdaptiveComputedTorque(ControlLaw):
    """Slotine-Li on the model estimate's structure, from its parameters; `gamma` scales the
    adaptation gain Gamma = gamma diag((|theta_0| + 1e-3)^2), each parameter relative to its
    prior. `frozen` stops the adaptation (the estimate is kept)."""

    name = 'adaptive_computed_torque'

    def __init__(self, model: RobotModel, gains: Gains, gamma: float = 1.0,
                 effort_limits: np.ndarray | None = None, lam: np.ndarray | None = None) -> None:
        super().__init__(model, gains, effort_limits)
        if not (np.isfinite(gamma) and gamma >= 0):
            raise ValueError(f'controller.adaptation.gamma: must be >= 0, got {gamma}')
        if lam is None:
            self.lam, self.k = split_gains(gains)
        else:   # given: K_D = (Kv - Lambda) M_hat, so both stay positive
            lam = np.asarray(lam, dtype=float)
            if lam.shape != gains.kv.shape or not np.all((lam > 0) & (lam < gains.kv)):
                raise ValueError(f'controller.adaptation.lambda: expected {model.dof} values, each above 0 '
                                 f'and below the joint\'s Kv {np.round(gains.kv, 6).tolist()}, got '
                                 f'{lam.tolist()}')
            self.lam, self.k = lam.copy(), gains.kv - lam
        self.theta0 = model.dynamic_parameters()
        self.theta = self.theta0.copy()
        self.gamma = float(gamma)
        self.Gamma = self.gamma * (np.abs(self.theta0) + 1e-3) ** 2
        n = model.dof
        self._floors = 1e-6 * np.trace(pseudo_inertias(self.theta0, n), axis1=1, axis2=2)
        self._floor_eye = self._floors[:, None, None] * np.eye(4)
        self._views = (self.theta[:10 * n], self.theta[10 * n:11 * n], self.theta[11 * n:])
        self.frozen = False
        self._last_t: float | None = None
        self.updates = 0

    def torque(self, t: float, q: np.ndarray, qd: np.ndarray, desired: Setpoint) -> np.ndarray:
        e, ed = q - desired.q, qd - desired.qd
        le = self.lam * e
        qr_d, qr_dd, s = desired.qd - le, desired.qdd - self.lam * ed, ed + le
        # Y theta, with the friction columns (diagonal) as vectors: the same, in fewer operations
        rigid = self.model.passive_regressor(q, qd, qr_d, qr_dd)
        slip = np.tanh(qd / self.model.friction_smoothing)
        inertial, fv, fc = self._views
        tau = cast(np.ndarray, rigid @ inertial + fv * qd + fc * slip
                   - self.model.mass_matrix_unchecked(q) @ (self.k * s))
        if self._last_t is not None and not self.frozen and t > self._last_t:
            # theta_hat' = -Gamma Y^T s over the period, then projected (in place: the views stay)
            grad = np.concatenate([rigid.T @ s, qd * s, slip * s])
            self.theta[:] = project_consistent(self.theta - (t - self._last_t) * self.Gamma * grad,
                                               self.model.dof, self._floors, self._floor_eye)
            self.updates += 1
        self._last_t = t
        return tau

    def estimate(self) -> np.ndarray:
        return self.theta.copy()

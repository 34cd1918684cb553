"""Identification of the dynamic parameters theta from measured motion: tau = Y(q, qd, qdd) theta.

Three steps, as the identification literature does them:
1. stack the regressor (RobotModel.regressor: Pinocchio's joint-torque regressor plus viscous
   and Coulomb friction columns) over the samples;
2. find the base parameters, the combinations of theta that the data determine, by QR with
   column pivoting (Gautier 1990), and solve them by least squares;
3. return a physically consistent full theta: every body's pseudo-inertia positive definite,
   through its log-Cholesky parameters (Rucker and Wensing 2022), friction non-negative, and
   closest to the prior among the sets that explain the data (Wensing et al. 2017).
Samples are taken at the middle of each control step, where the held torque is known exactly
(step_midpoints), optionally after a zero-phase smoothing of the states against encoder noise.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np
import pinocchio as pin

from robot_control.core.model import RobotModel

__all__ = ['BaseParameters', 'Identification', 'stack_regressor', 'base_parameters', 'identify',
           'step_midpoints', 'parameter_names', 'is_physically_consistent', 'regressor_condition']

BODY_NAMES = ('m', 'mcx', 'mcy', 'mcz', 'Ixx', 'Ixy', 'Iyy', 'Ixz', 'Iyz', 'Izz')


def parameter_names(model: RobotModel) -> list[str]:
    """One name per entry of RobotModel.dynamic_parameters (joint name, then the quantity)."""
    names = [f'{j}.{p}' for j in model.joint_names for p in BODY_NAMES]
    return names + [f'{j}.fv' for j in model.joint_names] + [f'{j}.fc' for j in model.joint_names]


def stack_regressor(model: RobotModel, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
    """W: the regressors of the k samples (rows of q, qd, qdd) stacked, (k n) x 12 n."""
    return np.vstack([model.regressor(q[k], qd[k], qdd[k]) for k in range(len(q))])


@dataclass(frozen=True)
class BaseParameters:
    """beta = theta[independent] + combination @ theta[dependent]: what the data determine."""

    independent: np.ndarray
    dependent: np.ndarray
    combination: np.ndarray
    condition: float               # regressor_condition of W

    def of(self, theta: np.ndarray) -> np.ndarray:
        return cast(np.ndarray, theta[self.independent] + self.combination @ theta[self.dependent])

    @property
    def rank(self) -> int:
        return len(self.independent)


def base_parameters(W: np.ndarray, tol: float = 1e-8) -> BaseParameters:
    """The base parameters of W by QR with column pivoting; columns whose diagonal in R is below
    `tol` times the largest are the dependent (or unexcited) ones."""
    from scipy.linalg import qr, solve_triangular
    _, R, perm = qr(W, mode='economic', pivoting=True)
    d = np.abs(np.diag(R))
    r = int(np.sum(d > tol * d[0])) if d.size and d[0] > 0 else 0
    K = solve_triangular(R[:r, :r], R[:r, r:]) if r else np.zeros((0, W.shape[1]))
    return BaseParameters(np.asarray(perm[:r]), np.asarray(perm[r:]), np.asarray(K),
                          regressor_condition(W, tol))


def regressor_condition(W: np.ndarray, tol: float = 1e-8) -> float:
    """The condition number of the regressor on what it determines: its largest singular value
    over its smallest one above `tol` times the largest (numpy only: node processes call it)."""
    sv = np.linalg.svd(np.linalg.qr(W, mode='r'), compute_uv=False)
    if not sv.size or sv[0] <= 0:
        return float('inf')
    return float(sv[0] / sv[sv > tol * sv[0]][-1])


def step_midpoints(q: np.ndarray, qd: np.ndarray, tau: np.ndarray, dt: float,
                   window: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Samples (q, qd, qdd, tau) at the middle of each control step, from states at its ends.

    The plant holds each command over its step, so tau is known exactly there, and the mean
    acceleration over the step is (qd[k+1] - qd[k]) / dt: second-order accurate at the midpoint,
    with no lag. With `window` (odd, >= 5), the samples and the torque are then smoothed alike by
    a cubic Savitzky-Golay filter over that many samples, a symmetric (zero-phase) filter, against
    encoder noise: a torque that the noise itself shook is filtered as the motion it caused.
    """
    q, qd, tau = np.asarray(q, float), np.asarray(qd, float), np.asarray(tau, float)
    qm, qdm, qdd, tm = 0.5 * (q[1:] + q[:-1]), 0.5 * (qd[1:] + qd[:-1]), (qd[1:] - qd[:-1]) / dt, tau[:-1]
    if window:   # the same filter on both sides of tau = Y theta (parallel filtering)
        from scipy.signal import savgol_filter
        qm, qdm, qdd, tm = (savgol_filter(x, window, 3, axis=0, mode='interp') for x in (qm, qdm, qdd, tm))
    return qm, qdm, qdd, tm


def is_physically_consistent(theta: np.ndarray, dof: int, tol: float = 0.0) -> bool:
    """Every body's pseudo-inertia positive definite (mass > 0 with it) and friction >= 0."""
    for i in range(dof):
        J = pin.PseudoInertia.FromDynamicParameters(theta[10 * i:10 * i + 10].copy()).toMatrix()
        if np.linalg.eigvalsh(0.5 * (J + J.T))[0] <= tol:
            return False
    return bool(np.all(theta[10 * dof:] >= 0.0))


@dataclass(frozen=True)
class Identification:
    """The result: the consistent theta and its model, the base parameters and their values."""

    theta: np.ndarray
    model: RobotModel
    base: BaseParameters
    base_values: np.ndarray          # least squares, from the data alone
    residual_rms: np.ndarray         # per joint, of the consistent theta on the data (N m)
    peak_torque: np.ndarray          # per joint, of the data (N m)
    condition: float                 # of the base-parameter regressor


def _log_cholesky_of(theta_body: np.ndarray) -> np.ndarray:
    """phi with LogCholeskyParameters(phi) nearest theta_body (exactly it when the body's
    pseudo-inertia is positive definite; a singular one, a rod or a point mass, is approached)."""
    from scipy.optimize import least_squares

    def res(phi: np.ndarray) -> np.ndarray:
        return cast(np.ndarray, pin.LogCholeskyParameters(phi).toDynamicParameters() - theta_body)

    def jac(phi: np.ndarray) -> np.ndarray:
        return cast(np.ndarray, pin.LogCholeskyParameters(phi).calculateJacobian())
    phi0 = np.zeros(10)
    phi0[0] = 0.5 * np.log(max(theta_body[0], 1e-9))
    return cast(np.ndarray, least_squares(res, phi0, jac=jac, xtol=1e-15, ftol=1e-15, gtol=1e-15).x)


def identify(prior: RobotModel, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, tau: np.ndarray,
             prior_weight: float = 1e-3, tol: float = 1e-8) -> Identification:
    """theta from k samples (rows: q, qd, qdd, the applied tau), consistent and near the prior.

    Minimises |W theta(x) - tau|^2 + w^2 |x - x_prior|^2 over x = (phi, psi): phi each body's
    log-Cholesky parameters, psi the square roots of the friction coefficients (Levenberg-
    Marquardt). w is `prior_weight` times the
    data's scale (|Q^T tau| per parameter): the prior decides only what the data leave free, and
    a singular pseudo-inertia is infinitely far from it (phi -> -inf), so the result stays
    strictly consistent.
    """
    from scipy.optimize import least_squares
    n = prior.dof
    W = stack_regressor(prior, q, qd, qdd)
    y = np.asarray(tau, float).reshape(-1)
    base = base_parameters(W, tol)
    Wb = W[:, base.independent]   # W theta = W[:, independent] beta (W's dependent columns are combinations)
    beta, *_ = np.linalg.lstsq(Wb, y, rcond=None)
    # the data term through the thin QR of W: |W t - y|^2 = |R t - Q^T y|^2 + const
    Q, R = np.linalg.qr(W)
    z = Q.T @ y
    prior_theta = prior.dynamic_parameters()
    w = prior_weight * float(np.linalg.norm(z)) / np.sqrt(12 * n)
    # x = (phi, psi): each body's log-Cholesky parameters, and friction = psi^2 (>= 0, smooth)
    x0 = np.concatenate([*(_log_cholesky_of(prior_theta[10 * i:10 * i + 10]) for i in range(n)),
                         np.sqrt(np.maximum(prior_theta[10 * n:], 0.0))])

    def theta_of(x: np.ndarray) -> np.ndarray:
        bodies = [pin.LogCholeskyParameters(x[10 * i:10 * i + 10]).toDynamicParameters() for i in range(n)]
        return np.concatenate([*bodies, x[10 * n:] ** 2])

    def dtheta(x: np.ndarray) -> np.ndarray:
        J = np.diag(np.concatenate([np.ones(10 * n), 2.0 * x[10 * n:]]))
        for i in range(n):
            J[10 * i:10 * i + 10, 10 * i:10 * i + 10] = pin.LogCholeskyParameters(
                x[10 * i:10 * i + 10]).calculateJacobian()
        return J

    # the prior's pull is measured in these coordinates: a body whose pseudo-inertia nears
    # singular is infinitely far from any consistent prior, so the fit stays inside
    eye = np.eye(12 * n)

    def res(x: np.ndarray) -> np.ndarray:
        return np.concatenate([R @ theta_of(x) - z, w * (x - x0)])

    def jac(x: np.ndarray) -> np.ndarray:
        return np.vstack([R @ dtheta(x), w * eye])
    # at most 200 evaluations: the data's directions converge in tens; what is left is the slow
    # drift of the prior's weak pull in the directions the data leave free (on the Panda, the
    # held-out torque residual is the same after 100 and after 400)
    fit = least_squares(res, x0, jac=jac, method='lm', xtol=1e-10, ftol=1e-10, gtol=1e-10, max_nfev=200)
    theta = theta_of(fit.x)
    model = prior.with_dynamic_parameters(theta)
    pred = (W @ theta).reshape(-1, n)
    meas = np.asarray(tau, float).reshape(-1, n)
    return Identification(theta, model, base, beta,
                          np.sqrt(np.mean((pred - meas) ** 2, axis=0)), np.max(np.abs(meas), axis=0),
                          base.condition)

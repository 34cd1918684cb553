"""Batched closed-form dynamics of a planar 2R arm: many models (runs) in one numpy call.

The robustness study simulates hundreds of perturbed controller models along the same
trajectory. Pinocchio evaluates one model at a time (about 2 us a call, plus Python), so
the study evaluates every run's M, C, G at once here instead, from the same YAML chain
(`ChainDescription`) that `RobotModel` hands to Pinocchio, and the control laws of
`robot_control.core.laws` run on it unchanged (their `torque` is written for any batch
shape). Checked against Pinocchio to 1e-9 in test/test_batch.py. The equations are in
:class:`PlanarTwoLinkBatch`'s docstring; see docs/studies.md (batching).
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, cast

import numpy as np

from robot_control.core.model import ChainDescription, JointSpec, ModelError, chain_friction

__all__ = ['PlanarTwoLinkBatch']


def _planar(desc: ChainDescription) -> None:
    """Only what the closed form covers: two revolute joints about +z, no joint rotation."""
    if len(desc.joints) != 2 or any(j.type != 'revolute' for j in desc.joints):
        raise ModelError('batch: the batched model is for two revolute joints')
    for j in desc.joints:
        if not (np.allclose(j.axis, [0.0, 0.0, 1.0]) and np.allclose(j.rpy, 0.0)):
            raise ModelError(f'batch: joint {j.name} must turn about +z with rpy 0 (planar 2R)')


class PlanarTwoLinkBatch:
    """M, C, G, F, inverse and forward dynamics and tip kinematics of `runs` planar 2R models.

    The methods follow `RobotModel`'s names and meaning, without its input checks, for
    q, qd of shape (..., 2); results carry a leading runs axis (size 1 broadcasts).

    Each body is reduced to what planar motion about z needs: mass m, first moment h = m c
    (x, y, in its joint frame) and inertia J about its joint axis. Body 2 is link 2 plus the
    payload. With o the joint-2 origin in link 1's frame and d(q2) = o . R(q2) h2:

        M11 = J1 + m2 |o|^2 + J2 + 2 d,  M12 = J2 + d,  M22 = J2
        C1  = d'(q2) (2 qd1 qd2 + qd2^2),  C2 = -d'(q2) qd1^2
        G2  = -g . S R(q1 + q2) h2,        G1 = -g . S R(q1) (h1 + m2 o) + G2

    (S: rotation by +90 deg), the Lagrangian of the chain. Every parameter is an array with
    one entry per run, so a q of shape (n,) or (runs, n) broadcasts against them.
    """

    dof = 2

    def __init__(self, descriptions: Sequence[ChainDescription]) -> None:
        if not descriptions:
            raise ModelError('batch: no models')
        for d in descriptions:
            _planar(d)
        first = descriptions[0]
        self.runs = len(descriptions)
        self.joint_names = tuple(j.name for j in first.joints)
        self.effort_limits = np.array([j.effort_limit for j in first.joints], dtype=float)
        self.position_lower = np.full(2, -np.inf)
        self.position_upper = np.full(2, np.inf)
        self.velocity_limits = np.full(2, np.inf)
        self.has_tip = first.tip is not None
        self._friction = chain_friction(first)
        self.has_friction = bool(np.any(self._friction.viscous) or np.any(self._friction.coulomb))
        for d in descriptions[1:]:
            f = chain_friction(d)
            same = (np.array_equal(f.viscous, self._friction.viscous)
                    and np.array_equal(f.coulomb, self._friction.coulomb)
                    and f.smoothing == self._friction.smoothing
                    and [j.effort_limit for j in d.joints] == list(self.effort_limits)
                    and (d.tip is not None) == self.has_tip)
            if not same:
                raise ModelError('batch: the models differ in friction, effort limits or tip')

        def col(f: Callable[[ChainDescription], Any]) -> np.ndarray:   # one entry per run
            return np.array([f(d) for d in descriptions], dtype=float)

        def j1(d: ChainDescription) -> JointSpec:
            return d.joints[0]

        def j2(d: ChainDescription) -> JointSpec:
            return d.joints[1]
        pm = col(lambda d: d.payload.mass if d.payload is not None else 0.0)
        pp = col(lambda d: d.payload.position[:2] if d.payload is not None else np.zeros(2))
        m1, c1 = col(lambda d: j1(d).mass), col(lambda d: j1(d).com[:2])
        m2l, c2 = col(lambda d: j2(d).mass), col(lambda d: j2(d).com[:2])
        self._m2 = m2l + pm
        h1 = m1[:, None] * c1
        h2 = m2l[:, None] * c2 + pm[:, None] * pp
        self._J1 = col(lambda d: j1(d).inertia[2, 2]) + m1 * np.sum(c1**2, axis=1)
        self._J2 = col(lambda d: j2(d).inertia[2,
                                               2]) + m2l * np.sum(c2**2, axis=1) + pm * np.sum(pp**2, axis=1)
        o = col(lambda d: j2(d).origin[:2])
        self._o2 = np.sum(o**2, axis=1)
        # d(q2) = A cos q2 + B sin q2
        self._A = o[:, 0] * h2[:, 0] + o[:, 1] * h2[:, 1]
        self._B = o[:, 1] * h2[:, 0] - o[:, 0] * h2[:, 1]
        self._h1o = h1 + self._m2[:, None] * o
        self._h2 = h2
        self._g = col(lambda d: d.gravity[0]), col(lambda d: d.gravity[1])
        self._o = o
        self._base = col(lambda d: j1(d).origin)
        tips = col(lambda d: d.tip if d.tip is not None else np.zeros(3))
        self._tip = tips[:, :2]
        self._z = self._base[:, 2] + col(lambda d: j2(d).origin[2]) + tips[:, 2]

    @classmethod
    def of(cls, description: ChainDescription) -> PlanarTwoLinkBatch:
        """One model (runs = 1), e.g. the true plant that every run shares."""
        return cls([description])

    # -- dynamics -----------------------------------------------------------------------
    def _d(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c2, s2 = np.cos(q[..., 1]), np.sin(q[..., 1])
        return self._A * c2 + self._B * s2, self._B * c2 - self._A * s2   # d, d'

    def _mass(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """M11, M12, M22 (M22 broadcast to d's shape, for np.stack)."""
        return self._J1 + self._m2 * self._o2 + self._J2 + 2.0 * d, self._J2 + d, self._J2 + 0.0 * d

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        m11, m12, m22 = self._mass(self._d(q)[0])
        return np.stack([np.stack([m11, m12], -1), np.stack([m12, m22], -1)], -2)

    def _coriolis(self, dd: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        v1, v2 = qd[..., 0], qd[..., 1]
        return dd * (2.0 * v1 * v2 + v2 * v2), -dd * v1 * v1

    def coriolis(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        return np.stack(self._coriolis(self._d(q)[1], qd), -1)

    def _gravity(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q1, q12 = q[..., 0], q[..., 0] + q[..., 1]
        gx, gy = self._g

        def lever(a: np.ndarray, h: np.ndarray) -> np.ndarray:   # -g . S R(a) h
            c, s = np.cos(a), np.sin(a)
            return cast(np.ndarray, gx * (s * h[:, 0] + c * h[:, 1]) - gy * (c * h[:, 0] - s * h[:, 1]))
        g2 = lever(q12, self._h2)
        return lever(q1, self._h1o) + g2, g2

    def gravity(self, q: np.ndarray) -> np.ndarray:
        return np.stack(self._gravity(q), -1)

    def friction(self, qd: np.ndarray) -> np.ndarray:
        return self._friction.torque(qd)

    def _bias(self, q: np.ndarray, qd: np.ndarray, dd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """C + G + F, per joint."""
        c1, c2 = self._coriolis(dd, qd)
        g1, g2 = self._gravity(q)
        b1, b2 = c1 + g1, c2 + g2
        if self.has_friction:
            f = self.friction(qd)
            b1, b2 = b1 + f[..., 0], b2 + f[..., 1]
        return b1, b2

    def inverse_dynamics(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """tau = M(q) qdd + C(q, qd) + G(q) + F(qd)."""
        d, dd = self._d(q)
        m11, m12, m22 = self._mass(d)
        b1, b2 = self._bias(q, qd, dd)
        a1, a2 = qdd[..., 0], qdd[..., 1]
        return np.stack([m11 * a1 + m12 * a2 + b1, m12 * a1 + m22 * a2 + b2], -1)

    def forward_dynamics_unchecked(self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """qdd = M(q)^-1 (tau - C - G - F), by the 2x2 inverse."""
        d, dd = self._d(q)
        m11, m12, m22 = self._mass(d)
        b1, b2 = self._bias(q, qd, dd)
        r1, r2 = tau[..., 0] - b1, tau[..., 1] - b2
        det = m11 * m22 - m12 * m12
        return np.stack([(m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det], -1)

    forward_dynamics = forward_dynamics_unchecked

    # -- kinematics (the tip point; rotations about z keep its height) -------------------
    def _angles(self, q: np.ndarray) -> tuple[np.ndarray, ...]:
        q1, q12 = q[..., 0], q[..., 0] + q[..., 1]
        return np.cos(q1), np.sin(q1), np.cos(q12), np.sin(q12)

    def _arms(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """R(q1) o and R(q1 + q2) t, as x and y."""
        c1, s1, c12, s12 = self._angles(q)
        o, t = self._o, self._tip
        return (c1 * o[:, 0] - s1 * o[:, 1], s1 * o[:, 0] + c1 * o[:, 1],
                c12 * t[:, 0] - s12 * t[:, 1], s12 * t[:, 0] + c12 * t[:, 1])

    def tip_position(self, q: np.ndarray) -> np.ndarray:
        ox, oy, tx, ty = self._arms(q)
        return np.stack([self._base[:, 0] + ox + tx, self._base[:, 1] + oy + ty, self._z + 0.0 * ox], -1)

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """6 x 2 tip Jacobian (linear rows first), world-aligned axes, as RobotModel.jacobian."""
        ox, oy, tx, ty = self._arms(q)
        zero, one = 0.0 * ox, 1.0 + 0.0 * ox
        # d/dq of R(a) v is S R(a) v = (-y, x)
        col2 = [-ty, tx, zero, zero, zero, one]
        col1 = [-(oy + ty), ox + tx, zero, zero, zero, one]
        return np.stack([np.stack(col1, -1), np.stack(col2, -1)], -1)

    def jacobian_dot_qd(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Jdot qd (6,): the tip's acceleration at qdd = 0, -qd1^2 R(q1) o - (qd1 + qd2)^2 R(q1 + q2) t."""
        ox, oy, tx, ty = self._arms(q)
        w1, w12 = qd[..., 0] ** 2, (qd[..., 0] + qd[..., 1]) ** 2
        zero = 0.0 * ox
        return np.stack([-w1 * ox - w12 * tx, -w1 * oy - w12 * ty, zero, zero, zero, zero], -1)

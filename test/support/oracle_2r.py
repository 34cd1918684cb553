"""Closed-form dynamics of the lecture's planar 2R arm, written out by hand as a test oracle.

Vertical x-y plane, gravity along -Y, q1 measured from +X, q2 relative to link 1. Each link
is a rigid body with its CG on the link line at r_i and inertia I_i about the CG (about z);
the payload is a point mass at the tip (distance l2 from joint 2). Nothing here uses
Pinocchio or robot_control, so it is an independent check of the model.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np


@dataclass(frozen=True)
class TwoLinkParams:
    m1: float = 12.456      # stated
    r1: float = 0.773       # stated
    l1: float = 1.0         # stated
    I1: float = 1.042       # stated (about the CG)
    m2: float = 8.0         # assumed (docs/studies.md)
    r2: float = 0.4         # assumed
    l2: float = 1.0         # assumed
    I2: float = 0.6666666667  # assumed m2/12 = 8/12, to the 10 digits config/lecture_2r.yaml and
    #                            cases.yaml write (exact 8/12 differs by 3e-11, seen at 1e-10)
    mp: float = 2.5         # stated payload, a point mass at the tip
    g: float = 9.81

    def perturbed(self, mass: float, com: float, sign: float = 1.0) -> TwoLinkParams:
        """The documented estimate: masses and CG inertias x (1 + s mass), CG offsets x (1 + s com).

        Link lengths and the payload position (the tip) are kinematics and stay exact.
        """
        km, kc = 1.0 + sign * mass, 1.0 + sign * com
        return replace(self, m1=self.m1 * km, I1=self.I1 * km, r1=self.r1 * kc,
                       m2=self.m2 * km, I2=self.I2 * km, r2=self.r2 * kc, mp=self.mp * km)


LECTURE = TwoLinkParams()


def mass_matrix(p: TwoLinkParams, q: np.ndarray) -> np.ndarray:
    c2 = np.cos(q[1])
    m22 = p.I2 + p.m2 * p.r2**2 + p.mp * p.l2**2
    m12 = m22 + (p.m2 * p.r2 + p.mp * p.l2) * p.l1 * c2
    m11 = (p.I1 + p.m1 * p.r1**2 + (p.m2 + p.mp) * p.l1**2 + m22
           + 2.0 * (p.m2 * p.r2 + p.mp * p.l2) * p.l1 * c2)
    return np.array([[m11, m12], [m12, m22]])


def coriolis(p: TwoLinkParams, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """C(q, qd) qd."""
    h = (p.m2 * p.r2 + p.mp * p.l2) * p.l1 * np.sin(q[1])
    return np.array([-h * (2.0 * qd[0] * qd[1] + qd[1]**2), h * qd[0]**2])


def gravity(p: TwoLinkParams, q: np.ndarray) -> np.ndarray:
    c1, c12 = np.cos(q[0]), np.cos(q[0] + q[1])
    g2 = p.g * (p.m2 * p.r2 + p.mp * p.l2) * c12
    return np.array([p.g * (p.m1 * p.r1 + (p.m2 + p.mp) * p.l1) * c1 + g2, g2])


def potential(p: TwoLinkParams, q: np.ndarray) -> float:
    """Gravitational potential energy, zero at y = 0."""
    s1, s12 = np.sin(q[0]), np.sin(q[0] + q[1])
    return p.g * ((p.m1 * p.r1 + (p.m2 + p.mp) * p.l1) * s1 + (p.m2 * p.r2 + p.mp * p.l2) * s12)


def kinetic(p: TwoLinkParams, q: np.ndarray, qd: np.ndarray) -> float:
    return 0.5 * float(qd @ mass_matrix(p, q) @ qd)


def tip(p: TwoLinkParams, q: np.ndarray) -> np.ndarray:
    return np.array([p.l1 * np.cos(q[0]) + p.l2 * np.cos(q[0] + q[1]),
                     p.l1 * np.sin(q[0]) + p.l2 * np.sin(q[0] + q[1]), 0.0])

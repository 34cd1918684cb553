"""The five-axis servo as hardware (lecture slides 19-24): a legacy voltage loop per joint
driving a DC motor through a gear reduction. Its gains cannot be changed; only its
reference can (control.ServoReference shapes it).

Per joint i, at the servo's own rate (every plant substep, voltage held over it):

    V_i = sat(Kp_i dz(theta*_i - theta_i) - Kv_i thetadot_i, V_max_i)       (the existing law)
    tau_i = N_i Kt_i (V_i - N_i Kt_i thetadot_i) / R_i                      (motor at the joint)

The electrical time constant is neglected (L/R is far below the 0.5 ms substep), the rotor
inertia is reflected as N^2 J_m on M's diagonal, and backlash is a dead zone on the position
error (the usual first-order stand-in for a two-mass lash model, chosen so the plant stays
one rigid chain). See docs/servo.md; the units are in :class:`ServoDrive`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np

from robot_control.core.validation import ConfigError

__all__ = ['ServoDrive', 'SERVO_KEYS', 'dead_zone']

#: Per-joint parameters of the `servo` section, in this order in ServoDrive.
SERVO_KEYS = ('kp', 'kv', 'motor_constant', 'resistance', 'gear_ratio', 'rotor_inertia', 'backlash',
              'voltage_limit')


def dead_zone(e: np.ndarray, width: np.ndarray) -> np.ndarray:
    """e with the band |e| <= width/2 taken out (zero inside, shifted outside)."""
    half = 0.5 * width
    return np.where(e > half, e - half, np.where(e < -half, e + half, 0.0))


@dataclass(frozen=True)
class ServoDrive:
    """The legacy servo, motor and gear of every joint (arrays of length dof).

    Units: Kp in V/rad, Kv in V s/rad, Kt (motor_constant) in N m/A (= V s/rad, back-EMF
    constant), R in ohm, J_m (rotor_inertia) in kg m^2 at the motor, b (backlash) in rad at the
    joint, V_max (voltage_limit) in V. The gear's viscous and Coulomb friction is the robot's
    joint friction (robot.<joint>.friction_viscous / friction_coulomb, at the joint, so it is
    written once). Backlash: the motor turns through the lash (+-b/2) before it pushes the
    load (no impacts, no motor-side state).
    """

    kp: np.ndarray
    kv: np.ndarray
    motor_constant: np.ndarray
    resistance: np.ndarray
    gear_ratio: np.ndarray
    rotor_inertia: np.ndarray
    backlash: np.ndarray
    voltage_limit: np.ndarray

    def __post_init__(self) -> None:
        n = self.kp.shape[0]
        for key in SERVO_KEYS:
            v = getattr(self, key)
            if v.shape != (n,) or not np.all(np.isfinite(v)):
                raise ConfigError(f'servo.{key}: expected {n} finite values, got {np.asarray(v).tolist()}')
            # backlash and rotor inertia may be 0 (none); the rest must be > 0
            if np.any(v < 0) or (key not in ('backlash', 'rotor_inertia') and np.any(v <= 0)):
                raise ConfigError(f'servo.{key}: must be '
                                  f'{">= 0" if key in ("backlash", "rotor_inertia") else "> 0"}'
                                  f', got {v.tolist()}')

    @property
    def dof(self) -> int:
        return int(self.kp.shape[0])

    @property
    def torque_per_volt(self) -> np.ndarray:
        """N Kt / R (N m/V at the joint, at stall)."""
        return cast(np.ndarray, self.gear_ratio * self.motor_constant / self.resistance)

    @property
    def back_emf_damping(self) -> np.ndarray:
        """N^2 Kt^2 / R (N m s/rad at the joint): the motor's own damping."""
        return cast(np.ndarray, self.torque_per_volt * self.gear_ratio * self.motor_constant)

    @property
    def reflected_inertia(self) -> np.ndarray:
        """N^2 J_m (kg m^2 at the joint)."""
        return cast(np.ndarray, self.gear_ratio ** 2 * self.rotor_inertia)

    def voltage(self, reference: np.ndarray, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, bool]:
        """The existing law V = Kp (theta* - theta) - Kv thetadot, with the lash, clipped at V_max;
        and whether any joint hit its limit."""
        v = self.kp * dead_zone(reference - q, self.backlash) - self.kv * qd
        saturated = bool(np.any(np.abs(v) > self.voltage_limit))
        return (np.clip(v, -self.voltage_limit, self.voltage_limit) if saturated else v), saturated

    def joint_torque(self, voltage: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Motor torque at the joint: N Kt i, i = (V - back-EMF) / R."""
        return cast(np.ndarray, self.torque_per_volt * (voltage - self.gear_ratio * self.motor_constant * qd))

    def model_voltage(self, tau: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """V_mdl for a joint torque tau at speed qd: the motor characteristic (torque-speed line) inverted."""
        return cast(np.ndarray, tau / self.torque_per_volt + self.gear_ratio * self.motor_constant * qd)

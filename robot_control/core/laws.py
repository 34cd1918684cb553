"""Control law partitioning: tau = alpha tau' + beta, tau' = qdd_d + Kv e' + Kp e.

Each law is a small object with `update(t, q, qd, desired) -> tau`. The only state a law
keeps is its saturation counter (`saturations`, `last_saturated`). Models passed to laws
are the controller's *estimates* (M_hat, C_hat, G_hat, F_hat).

`torque` is written for any batch shape: with a batched model (robot_control.core.batch) and
q, qd of shape (runs, n), one call computes every run's torque (`update_batch`).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
from numpy.typing import ArrayLike

from robot_control.core.model import RobotModel
from robot_control.core.servo import ServoDrive
from robot_control.core.trajectory import Setpoint, matvec, solve_task
from robot_control.core.validation import ConfigError, as_vector

__all__ = ['Gains', 'ControlLaw', 'PD', 'PDGravity', 'ComputedTorque', 'FeedForward',
           'CartesianComputedTorque', 'ReferenceShapedServo', 'ServoReference', 'shape_reference', 'LAWS',
           'SERVO_LAWS', 'make_law']


@dataclass(frozen=True)
class Gains:
    """Diagonal Kp, Kv (positive)."""

    kp: np.ndarray
    kv: np.ndarray

    def __post_init__(self) -> None:
        for name, g in (('kp', self.kp), ('kv', self.kv)):
            if g.ndim != 1 or not np.all(np.isfinite(g)) or np.any(g <= 0):
                raise ConfigError(f'controller.{name}: gains must be finite and > 0, got {g.tolist()}')
        if self.kp.shape != self.kv.shape:
            raise ConfigError('controller.kp/kv: lengths differ')

    @classmethod
    def from_natural_frequency(cls, omega: ArrayLike, zeta: ArrayLike) -> Gains:
        """Kp = w^2, Kv = 2 zeta w (critical damping at zeta = 1 for a unit inertia)."""
        w, z = np.asarray(omega, dtype=float), np.asarray(zeta, dtype=float)
        if w.shape != z.shape or not np.all(np.isfinite(w)) or np.any(w <= 0) or np.any(z <= 0):
            raise ConfigError('controller.natural_frequency/damping_ratio: need equal lengths, values > 0')
        return cls(w**2, 2.0 * z * w)

    def servo(self, desired: Setpoint, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """tau' = qdd_d + Kv e' + Kp e."""
        return cast(np.ndarray, desired.qdd + self.kv * (desired.qd - qd) + self.kp * (desired.q - q))


class ControlLaw:
    """Base: checks inputs, applies the partitioned law, saturates at the model's limits."""

    name = 'base'

    def __init__(self, model: RobotModel, gains: Gains, effort_limits: np.ndarray | None = None) -> None:
        if gains.kp.shape != (model.dof,):
            raise ConfigError(f'controller.kp: expected {model.dof} gains, got {gains.kp.shape[0]}')
        self.model, self.gains = model, gains
        limits = model.effort_limits if effort_limits is None else np.asarray(effort_limits, dtype=float)
        self.effort_limits = limits
        self.saturations = 0
        self.last_saturated = False

    def update(self, t: float, q: Any, qd: Any, desired: Setpoint) -> np.ndarray:
        n = self.model.dof
        q, qd = as_vector('q', q, n), as_vector('qd', qd, n)
        for name in ('q', 'qd', 'qdd'):
            as_vector(f'desired.{name}', getattr(desired, name), n)
        if desired.effort is not None:
            as_vector('desired.effort', desired.effort, n)
        tau, sat = self.clip(self.torque(t, q, qd, desired))
        self.last_saturated = bool(sat)
        self.saturations += self.last_saturated
        return tau

    def update_batch(self, t: float, q: np.ndarray, qd: np.ndarray, desired: Setpoint
                     ) -> tuple[np.ndarray, np.ndarray | np.bool_]:
        """update() for a batch of runs (rows of q, qd) on a batched model: the clipped
        torques and which runs saturated. Unchecked, and counts nothing (the caller does)."""
        return self.clip(self.torque(t, q, qd, desired))

    def clip(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray | np.bool_]:
        """tau clipped at the effort limits, and whether it was beyond them (per run)."""
        over = np.abs(tau) > self.effort_limits
        if not over.any():   # the common case, kept cheap: this is on every control step
            return tau, (np.False_ if tau.ndim == 1 else np.zeros(tau.shape[:-1], dtype=bool))
        return np.clip(tau, -self.effort_limits, self.effort_limits), over.any(axis=-1)

    def torque(self, t: float, q: np.ndarray, qd: np.ndarray, desired: Setpoint) -> np.ndarray:
        raise NotImplementedError


class PD(ControlLaw):
    """alpha = I, beta = 0: no model."""

    name = 'pd'

    def torque(self, t: float, q: np.ndarray, qd: np.ndarray, desired: Setpoint) -> np.ndarray:
        return self.gains.servo(desired, q, qd)


class PDGravity(ControlLaw):
    """alpha = I, beta = G_hat(q): gravity compensation."""

    name = 'pd_gravity'

    def torque(self, t: float, q: np.ndarray, qd: np.ndarray, desired: Setpoint) -> np.ndarray:
        return cast(np.ndarray, self.gains.servo(desired, q, qd) + self.model.gravity(q))


class ComputedTorque(ControlLaw):
    """alpha = M_hat(q), beta = C_hat + G_hat + F_hat at the measured state.

    M tau' + C + G + F is exactly inverse dynamics with qdd = tau', so one RNEA does it.
    """

    name = 'computed_torque'

    def torque(self, t: float, q: np.ndarray, qd: np.ndarray, desired: Setpoint) -> np.ndarray:
        return self.model.inverse_dynamics(q, qd, self.gains.servo(desired, q, qd))


class FeedForward(ControlLaw):
    """alpha = M_hat(q_d), beta = C_hat + G_hat + F_hat at the desired state (not in the loop).

    When the setpoint carries `effort` (the model torque precomputed along the desired
    trajectory) it stands for M_hat(q_d) qdd_d + beta.
    """

    name = 'feedforward'

    def torque(self, t: float, q: np.ndarray, qd: np.ndarray, desired: Setpoint) -> np.ndarray:
        pd = self.gains.kv * (desired.qd - qd) + self.gains.kp * (desired.q - q)
        model_torque = desired.effort if desired.effort is not None else self.model_torque(desired)
        return cast(np.ndarray, model_torque + matvec(self.model.mass_matrix(desired.q), pd))

    def model_torque(self, desired: Setpoint) -> np.ndarray:
        """tau_mdl = M_hat(q_d) qdd_d + C_hat(q_d, qd_d) + G_hat(q_d) + F_hat(qd_d)."""
        return self.model.inverse_dynamics(desired.q, desired.qd, desired.qdd)


class CartesianComputedTorque(ControlLaw):
    """Computed torque on the tip position: xdd* = xdd_d + Kv (xd_d - xd) + Kp (x_d - x).

    qdd* = J^-1 (xdd* - Jdot qd), tau = M_hat qdd* + C_hat + G_hat + F_hat. The desired tip
    motion comes from q_d by the (exact) kinematics. For a redundant arm the joint-space
    servo acts in the null space of the task.
    """

    name = 'cartesian_computed_torque'

    def __init__(self, model: RobotModel, gains: Gains, task_gains: Gains, axes: Sequence[int],
                 effort_limits: np.ndarray | None = None) -> None:
        super().__init__(model, gains, effort_limits)
        if not model.has_tip:
            raise ConfigError('controller.law: cartesian_computed_torque needs a model with a tip')
        self.axes = list(axes)
        if task_gains.kp.shape != (len(self.axes),):
            raise ConfigError(f'controller.task_natural_frequency: expected {len(self.axes)} values')
        if len(self.axes) > model.dof:
            raise ConfigError(f'controller.task_axes: {len(self.axes)} task axes for {model.dof} joints')
        self.task_gains = task_gains

    def torque(self, t: float, q: np.ndarray, qd: np.ndarray, desired: Setpoint) -> np.ndarray:
        m, ax = self.model, self.axes
        x, J = m.tip_position(q)[..., ax], m.jacobian(q)[..., ax, :]
        x_d, J_d = m.tip_position(desired.q)[..., ax], m.jacobian(desired.q)[..., ax, :]
        xd_d = matvec(J_d, desired.qd)
        xdd_d = matvec(J_d, desired.qdd) + m.jacobian_dot_qd(desired.q, desired.qd)[..., ax]
        g = self.task_gains
        xdd_cmd = xdd_d + g.kv * (xd_d - matvec(J, qd)) + g.kp * (x_d - x)
        qdd = solve_task(J, xdd_cmd - m.jacobian_dot_qd(q, qd)[..., ax])
        if J.shape[-2] < J.shape[-1]:
            null = np.eye(m.dof) - np.linalg.pinv(J) @ J
            qdd = qdd + matvec(null, self.gains.servo(desired, q, qd))
        return m.inverse_dynamics(q, qd, qdd)


def shape_reference(desired: Setpoint, kp: np.ndarray, kv: np.ndarray,
                    model_voltage: np.ndarray | None = None) -> np.ndarray:
    """theta_d* = [V_mdl / Kp] + theta_d + thetadd_d / Kp + (Kv / Kp) thetad_d (slides 20-21)."""
    star = desired.q + desired.qdd / kp + (kv / kp) * desired.qd
    return cast(np.ndarray, star if model_voltage is None else star + model_voltage / kp)


class ReferenceShapedServo(ControlLaw):
    """A legacy servo V = Kp (theta_d* - theta) - Kv thetadot driven by a shaped reference.

    Without a model it reproduces the PD law (qdd_d + Kv e' + Kp e); with `model_based`,
    the lecture's slide-21 law tau_mdl + qdd_d + Kp e + Kv e' (a bias plus PD, unlike
    `FeedForward`, whose PD part is scaled by M(q_d)). `volts_per_nm` maps the model torque
    to the servo's input, as the motor characteristic chart does; the servo output is read
    back as torque through the same factor (1 by default: voltage in N m).
    """

    name = 'reference_shaping'

    def __init__(self, model: RobotModel, gains: Gains, model_based: bool = False, volts_per_nm: float = 1.0,
                 effort_limits: np.ndarray | None = None) -> None:
        super().__init__(model, gains, effort_limits)
        self.model_based, self.volts_per_nm = model_based, volts_per_nm

    def reference(self, desired: Setpoint) -> np.ndarray:
        v_mdl = None
        if self.model_based:
            tau_mdl = desired.effort if desired.effort is not None else self.model.inverse_dynamics(
                desired.q, desired.qd, desired.qdd)
            v_mdl = self.volts_per_nm * tau_mdl
        return shape_reference(desired, self.gains.kp, self.gains.kv, v_mdl)

    def torque(self, t: float, q: np.ndarray, qd: np.ndarray, desired: Setpoint) -> np.ndarray:
        voltage = self.gains.kp * (self.reference(desired) - q) - self.gains.kv * qd
        return cast(np.ndarray, voltage / self.volts_per_nm)


class ServoReference(ControlLaw):
    """The lecture's reference shaping for servo hardware (slides 20-21): the command is the
    position reference theta_d* sent to the plant's legacy servo, not a torque.

    - `servo_plain`: theta_d (what the existing servo was given);
    - `servo_pd_equivalent`: theta_d + thetadd_d / Kp + (Kv / Kp) thetad_d;
    - `servo_model_based`: and + V_mdl / Kp, V_mdl the motor voltage (characteristic chart,
      ServoDrive.model_voltage) for tau_mdl = M(theta_d) thetadd_d + C(theta_d, thetad_d) +
      G(theta_d) of the controller's (CAD) model, along the desired trajectory. No friction
      term: the lecture's tau_mdl has none, and a CAD model does not know the gears'.

    Kp, Kv are the servo's own gains (V/rad, V s/rad: `servo.kp`, `servo.kv`), which the
    shaping must know; nothing here saturates (the servo clips its voltage).
    """

    SHAPINGS = {'servo_plain': 'plain', 'servo_pd_equivalent': 'pd_equivalent',
                'servo_model_based': 'model_based'}

    def __init__(self, model: RobotModel, drive: ServoDrive, name: str = 'servo_model_based') -> None:
        if name not in self.SHAPINGS:
            raise ConfigError(f'controller.law: expected one of {", ".join(self.SHAPINGS)}, got {name!r}')
        super().__init__(model, Gains(drive.kp, drive.kv), np.full(model.dof, np.inf))
        self.name, self.shaping, self.drive = name, self.SHAPINGS[name], drive

    def reference(self, desired: Setpoint) -> np.ndarray:
        if self.shaping == 'plain':
            return np.array(desired.q, dtype=float)
        v_mdl = None
        if self.shaping == 'model_based':
            tau_mdl = self.model.inverse_dynamics(desired.q, desired.qd, desired.qdd, friction=False)
            v_mdl = self.drive.model_voltage(tau_mdl, desired.qd)
        return shape_reference(desired, self.gains.kp, self.gains.kv, v_mdl)

    def torque(self, t: float, q: np.ndarray, qd: np.ndarray, desired: Setpoint) -> np.ndarray:
        return self.reference(desired)  # a position reference, by name kept from the base class


#: Laws whose command is a position reference for the plant's servo mode (plant.mode servo).
SERVO_LAWS = tuple(ServoReference.SHAPINGS)

LAWS = ('pd', 'pd_gravity', 'computed_torque', 'feedforward', 'cartesian_computed_torque',
        'adaptive_computed_torque', 'reference_shaping', 'reference_shaping_model') + SERVO_LAWS


def make_law(name: str, model: RobotModel, gains: Gains, *, task_gains: Gains | None = None,
             task_axes: Sequence[int] = (0, 1, 2), effort_limits: np.ndarray | None = None,
             servo: ServoDrive | None = None) -> ControlLaw:
    """A law by its name in LAWS, on the controller's model estimate (the servo_* laws need
    the servo hardware, whose gains they use instead of `gains`)."""
    if name in SERVO_LAWS:
        if servo is None:
            raise ConfigError(f'controller.law: {name} needs the servo section (the servo hardware)')
        return ServoReference(model, servo, name)
    simple = {'pd': PD, 'pd_gravity': PDGravity, 'computed_torque': ComputedTorque,
              'feedforward': FeedForward}
    if name in simple:
        return simple[name](model, gains, effort_limits)
    if name == 'adaptive_computed_torque':   # it builds on this module, so it is made there
        raise ConfigError('controller.law: adaptive_computed_torque is made by '
                          'robot_control.core.adaptive.AdaptiveComputedTorque (or params.config.build_law)')
    if name == 'cartesian_computed_torque':
        tg = task_gains if task_gains is not None else Gains(gains.kp[:len(task_axes)],
                                                             gains.kv[:len(task_axes)])
        return CartesianComputedTorque(model, gains, tg, task_axes, effort_limits)
    if name in ('reference_shaping', 'reference_shaping_model'):
        return ReferenceShapedServo(model, gains, model_based=name.endswith('_model'),
                                    effort_limits=effort_limits)
    raise ConfigError(f'controller.law: unknown law {name!r}; expected one of {", ".join(LAWS)}')

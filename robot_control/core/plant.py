"""The simulated plant: the true model integrated by RK4 with the torque held over a step.

Two modes: `effort` (the command is the joint torque, held over the period) and `servo`
(the command is each joint's position reference theta*, and the legacy servo of
robot_control.core.servo turns it into motor voltage at every substep: the servo's own rate).
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from robot_control.core.model import RobotModel
from robot_control.core.servo import ServoDrive
from robot_control.core.validation import as_vector

__all__ = ['PlantState', 'Plant', 'PLANT_MODES', 'rk4', 'EncoderNoise']

PLANT_MODES = ('effort', 'servo')


@dataclass(frozen=True)
class PlantState:
    q: np.ndarray
    qd: np.ndarray


@dataclass(frozen=True)
class EncoderNoise:
    """What the encoders and tachometers report of the true state k: Gaussian noise of the given
    standard deviations, drawn from a generator seeded with (seed, k), so that every process that
    reports state k reports the same values (the plant node and the offline simulation), then
    positions rounded to `resolution` (rad; 0: not quantised)."""

    position_stddev: float = 0.0
    velocity_stddev: float = 0.0
    resolution: float = 0.0
    seed: int = 0

    @property
    def active(self) -> bool:
        return bool(self.position_stddev or self.velocity_stddev or self.resolution)

    def measure(self, k: int, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if not self.active:
            return q, qd
        rng = np.random.default_rng((self.seed, k))
        qm = q + self.position_stddev * rng.standard_normal(q.shape)
        qdm = qd + self.velocity_stddev * rng.standard_normal(qd.shape)
        if self.resolution:
            qm = np.round(qm / self.resolution) * self.resolution
        return qm, qdm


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

    Effort mode: efforts beyond the plant's limits are clipped (the actuator saturates).
    Servo mode (`servo` given): `step` takes position references; the servo's voltage is
    computed from the state at the start of every substep and held over it, the motor's
    torque (with its back-EMF) acts inside the RK4 stages, and the rotor inertia is on M's
    diagonal; voltages beyond V_max are clipped. `applied` holds the joint torque of the
    last substep's start (servo: `voltage` its voltage); `saturated` says whether the last
    step clipped an effort or a voltage.
    """

    def __init__(self, model: RobotModel, q0: Any, qd0: Any | None = None, substeps: int = 10,
                 effort_limits: np.ndarray | None = None, servo: ServoDrive | None = None) -> None:
        if not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f'substeps: must be an integer >= 1, got {substeps!r}')
        if servo is not None:
            if servo.dof != model.dof:
                raise ValueError(f'servo: {servo.dof} joints for a {model.dof}-joint model')
            model = model.with_armature(servo.reflected_inertia)
        self.model, self.substeps, self.servo = model, substeps, servo
        self.mode = 'effort' if servo is None else 'servo'
        self.saturated = False
        n = model.dof
        self.voltage = np.zeros(n)
        self.q = as_vector('q0', q0, n).copy()
        self.qd = np.zeros(n) if qd0 is None else as_vector('qd0', qd0, n).copy()
        self.effort_limits = (model.effort_limits if effort_limits is None
                              else np.asarray(effort_limits, float))
        self.applied = np.zeros(n)
        # steps that ended beyond the model's position / velocity limits (not enforced: counted)
        self.position_limit_steps = 0
        self.velocity_limit_steps = 0
        self._lo, self._hi, self._vmax = model.position_lower, model.position_upper, model.velocity_limits
        self._check_limits = bool(np.any(np.isfinite(np.concatenate([self._lo, self._hi, self._vmax]))))

    @property
    def state(self) -> PlantState:
        return PlantState(self.q.copy(), self.qd.copy())

    def step(self, command: Any, dt: float) -> PlantState:
        """Advance dt seconds with the command held: joint efforts (effort mode) or position
        references (servo mode); rejects a wrong-length or non-finite command."""
        if self.servo is not None:
            return self._step_servo(as_vector('reference', command, self.model.dof), dt)
        return self.step_effort(command, dt)

    def step_effort(self, tau: Any, dt: float) -> PlantState:
        """Advance dt seconds with joint efforts tau held (in servo mode the amplifier is off:
        0 V, so the motor only brakes by its back-EMF): the safe actions' path."""
        raw = as_vector('tau', tau, self.model.dof)
        tau = np.clip(raw, -self.effort_limits, self.effort_limits)
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f'dt: must be > 0, got {dt}')
        self.saturated = bool(np.any(np.abs(raw) > self.effort_limits))
        self.applied = tau
        if self.servo is not None:
            drive, zero = self.servo, np.zeros(self.model.dof)
            self.voltage = zero
            return self._integrate(lambda qd: tau + drive.joint_torque(zero, qd), None, dt)
        return self._integrate(None, tau, dt)

    def _step_servo(self, reference: np.ndarray, dt: float) -> PlantState:
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f'dt: must be > 0, got {dt}')
        drive = self.servo
        assert drive is not None
        n = self.model.dof
        saturated = False

        def at_substep(x: np.ndarray) -> Any:
            # the servo samples the encoders and tachos and holds its voltage for one substep
            nonlocal saturated
            v, sat = drive.voltage(reference, x[:n], x[n:])
            saturated |= sat
            self.voltage = v
            self.applied = drive.joint_torque(v, x[n:])
            return lambda qd: drive.joint_torque(v, qd)

        state = self._integrate(at_substep, None, dt, per_substep=True)
        self.saturated = saturated
        return state

    def _integrate(self, torque: Any, tau: np.ndarray | None, dt: float,
                   per_substep: bool = False) -> PlantState:
        """RK4 over dt in `substeps` steps, with the joint torque tau (constant), or torque(qd)
        (inside the stages), or per_substep: torque(x) -> torque(qd) made at each substep."""
        fd = self.model.forward_dynamics_unchecked  # inputs checked above
        n = self.model.dof
        concat = np.concatenate

        law = torque

        def f(x: np.ndarray) -> np.ndarray:  # x = [q, qd] -> x' = [qd, qdd]
            # tau is given whenever law is None (mypy cannot see that through the closure)
            return concat((x[n:], fd(x[:n], x[n:], tau if law is None else law(x[n:]))))  # type: ignore[arg-type]

        # one stacked state: half the small-array operations of separate q and qd (this
        # step is on the lockstep loop's critical path)
        x = concat((self.q, self.qd))
        if per_substep:
            h = dt / self.substeps
            for _ in range(self.substeps):
                law = torque(x)
                x = rk4(f, x, h, 1)
        else:
            x = rk4(f, x, dt, self.substeps)
        if not np.all(np.isfinite(x)):
            raise FloatingPointError('plant state became non-finite; step not taken')
        self.q, self.qd = x[:n].copy(), x[n:].copy()
        if self._check_limits:
            self.position_limit_steps += bool(np.any((self.q < self._lo) | (self.q > self._hi)))
            self.velocity_limit_steps += bool(np.any(np.abs(self.qd) > self._vmax))
        return self.state

"""Offline simulation of a law on the true plant, in two modes.

- `sampled`: the torque is computed at the control rate and held (zero-order hold),
  exactly what the ROS stack does; a lockstep stack run matches it number for number.
- `continuous`: the law is evaluated inside an adaptive high-accuracy integrator
  (DOP853), as in the lecture's simulations.

Time is kept in integer nanoseconds (t_k = k * period_ns) so every process that
samples the trajectory at step k uses the same float t.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np

from robot_control.core.laws import ControlLaw
from robot_control.core.model import RobotModel
from robot_control.core.plant import EncoderNoise, Plant, rk4
from robot_control.core.servo import ServoDrive
from robot_control.core.trajectory import Setpoint, Trajectory

__all__ = ['SimResult', 'BatchResult', 'period_ns', 'step_time', 'simulate', 'simulate_batch', 'MODES']

MODES = ('sampled', 'continuous')


def period_ns(rate_hz: float) -> int:
    return int(round(1e9 / rate_hz))


def step_time(k: int, period: int) -> float:
    """The float time of step k, the same in every process."""
    return (k * period) / 1e9


@dataclass
class SimResult:
    """Samples at the control instants t_k; tau[k] is the command for state k."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    q_d: np.ndarray
    qd_d: np.ndarray
    qdd_d: np.ndarray
    tau: np.ndarray
    tip: np.ndarray | None = None
    tip_d: np.ndarray | None = None
    saturations: int = 0
    info: dict[str, Any] = field(default_factory=dict)


def _tips(plant_model: RobotModel, q: np.ndarray,
          q_d: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None]:
    if not plant_model.has_tip:
        return None, None
    return (np.array([plant_model.tip_position(x) for x in q]),
            np.array([plant_model.tip_position(x) for x in q_d]))


def _steps(law: ControlLaw, trajectory: Trajectory, duration: float | None, rate_hz: float, feedforward: bool
           ) -> tuple[int, int, np.ndarray, Callable[[float], Setpoint]]:
    """Period (ns), number of steps, the step times and the setpoint at a time.

    With `feedforward`, setpoints carry the model torque precomputed by the law (as the
    trajectory publisher does for the feed-forward law); with a batched law, one per run.
    """
    T = trajectory.duration if duration is None else duration
    per = period_ns(rate_hz)
    n = int(round(T * 1e9 / per))
    ts = np.array([step_time(k, per) for k in range(n + 1)])

    def desired(t: float) -> Setpoint:
        sp = trajectory.sample(t)
        if feedforward and hasattr(law, 'model_torque'):
            sp = Setpoint(sp.t, sp.q, sp.qd, sp.qdd, law.model_torque(sp))
        return sp
    return per, n, ts, desired


def simulate(plant_model: RobotModel, law: ControlLaw, trajectory: Trajectory, duration: float | None = None,
             rate_hz: float = 200.0, mode: str = 'sampled', substeps: int = 10,
             q0: np.ndarray | None = None, feedforward: bool = False,
             servo: ServoDrive | None = None, noise: EncoderNoise | None = None) -> SimResult:
    """Run `law` on `plant_model` along `trajectory`, starting at its first point unless q0.

    With `feedforward`, setpoints carry the model torque precomputed by the law (as the
    trajectory publisher does for the feed-forward law). With `servo`, the plant is the
    servo hardware (plant.mode servo, sampled mode only): `law` gives position references,
    and `tau` holds them. With `noise` (sampled mode), the law sees and the result holds the
    measured states, as the plant node publishes them.
    """
    if mode not in MODES:
        raise ValueError(f'mode: expected one of {MODES}, got {mode!r}')
    if noise is not None and noise.active and mode != 'sampled':
        raise ValueError('mode: encoder noise is for the sampled mode (as on the stack)')
    if servo is not None and mode != 'sampled':
        raise ValueError('mode: the servo plant runs in sampled mode only (its servo is digital, at the '
                         'substep rate)')
    per, n, ts, desired = _steps(law, trajectory, duration, rate_hz, feedforward)
    start = trajectory.sample(0.0)
    q_init = start.q if q0 is None else np.asarray(q0, dtype=float)
    sps = [desired(t) for t in ts]
    dof = plant_model.dof
    q, qd, tau = np.zeros((n + 1, dof)), np.zeros((n + 1, dof)), np.zeros((n + 1, dof))
    servo_saturated = 0
    if mode == 'sampled':
        plant = Plant(plant_model, q_init, start.qd if q0 is None else None, substeps=substeps,
                      effort_limits=None if servo is not None else law.effort_limits, servo=servo)
        measure = (noise or EncoderNoise()).measure
        for k, t in enumerate(ts):
            q[k], qd[k] = measure(k, plant.q, plant.qd)
            tau[k] = law.update(t, q[k], qd[k], sps[k])
            if k < n:
                plant.step(tau[k], per / 1e9)  # the same dt as the sim_plant node
                servo_saturated += plant.saturated
    else:
        def rhs(t: float, x: np.ndarray) -> np.ndarray:
            qq, vv = x[:dof], x[dof:]
            u = law.update(t, qq, vv, desired(t))  # saturated at the law's effort limits
            return np.concatenate([vv, plant_model.forward_dynamics(qq, vv, u)])

        x0 = np.concatenate([q_init, start.qd if q0 is None else np.zeros(dof)])
        from scipy.integrate import solve_ivp  # only the continuous mode needs scipy
        sol = solve_ivp(rhs, (0.0, ts[-1]), x0, method='DOP853', t_eval=ts, rtol=1e-12, atol=1e-12,
                        max_step=(per / 1e9))
        if not sol.success:
            raise RuntimeError(f'continuous simulation failed: {sol.message}')
        law.saturations = 0
        q, qd = sol.y[:dof].T.copy(), sol.y[dof:].T.copy()
        for k, t in enumerate(ts):
            tau[k] = law.update(t, q[k], qd[k], sps[k])
    q_d = np.array([s.q for s in sps])
    tip, tip_d = _tips(plant_model, q, q_d)
    info = {'mode': mode, 'rate_hz': rate_hz, 'substeps': substeps}
    if servo is not None:
        info['servo_saturated_steps'] = servo_saturated
    return SimResult(ts, q, qd, q_d, np.array([s.qd for s in sps]), np.array([s.qdd for s in sps]),
                     tau, tip, tip_d, law.saturations, info)


@dataclass
class BatchResult:
    """`simulate_batch`'s runs, run r in row r: q[r, k] is state k, tau[r, k] its command."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    q_d: np.ndarray
    tau: np.ndarray
    tip_error: np.ndarray | None   # |x_d - x| (runs, steps + 1), as tracking_summary's max_tip_error
    saturations: np.ndarray        # saturated steps per run

    @property
    def max_tip_error(self) -> np.ndarray:
        if self.tip_error is None:
            raise ValueError('simulate_batch: the plant model has no tip')
        return cast(np.ndarray, np.max(self.tip_error, axis=1))


def simulate_batch(plant_model: Any, law: ControlLaw, trajectory: Trajectory, duration: float | None = None,
                   rate_hz: float = 200.0, substeps: int = 10, feedforward: bool = False) -> BatchResult:
    """`simulate(mode='sampled')` for every run of a batched law at once (robot_control.core.batch).

    The same steps: the law's torque at state k, held over the period, RK4 with `substeps`
    on the true plant `plant_model` (a batched model; one model broadcasts to every run),
    efforts clipped at the law's limits. Runs start at the trajectory's first point.
    The plant is one model (runs = 1) that every run shares; the law's model is batched.
    """
    if getattr(plant_model, 'runs', 1) != 1:
        raise ValueError('simulate_batch: the plant is one model that every run shares')
    per, n, ts, desired = _steps(law, trajectory, duration, rate_hz, feedforward)
    runs = getattr(law.model, 'runs', 1)
    dof = plant_model.dof
    start = trajectory.sample(0.0)
    x = np.tile(np.concatenate([start.q, start.qd]), (runs, 1))
    xs, taus = np.zeros((n + 1, runs, 2 * dof)), np.zeros((n + 1, runs, dof))
    q_d = np.zeros((n + 1, dof))
    saturations = np.zeros(runs, dtype=int)
    fd, lim, dt = plant_model.forward_dynamics_unchecked, law.effort_limits, per / 1e9
    for k, t in enumerate(ts):
        sp = desired(t)
        xs[k], q_d[k] = x, sp.q
        tau, sat = law.update_batch(t, x[:, :dof], x[:, dof:], sp)
        taus[k], saturations = tau, saturations + sat
        if k < n:
            u = np.clip(tau, -lim, lim)    # the plant's own clip, as Plant.step

            def f(y: np.ndarray) -> np.ndarray:  # y = [q, qd] per row -> [qd, qdd]
                return np.concatenate((y[:, dof:], fd(y[:, :dof], y[:, dof:], u)), axis=1)  # noqa: B023 (rk4 runs in this step)
            x = rk4(f, x, dt, substeps)
    q, qd = xs[:, :, :dof].transpose(1, 0, 2), xs[:, :, dof:].transpose(1, 0, 2)
    tip_error = None
    if plant_model.has_tip:
        tip_error = np.linalg.norm(plant_model.tip_position(q_d)[None] - plant_model.tip_position(q), axis=-1)
    return BatchResult(ts, q, qd, q_d, taus.transpose(1, 0, 2), tip_error, saturations)

"""`robot-control study identification`: what a learnt model buys, offline on three arms.

For the lecture 2R, the five-axis arm and the Panda, from a controller prior with every mass
10 % and every CG offset 5 % off: one excitation run under computed torque with the prior,
identification from its samples (as `robot-control identify` does from a bag), then the
arm's evaluation case under computed torque with the prior, the identified and the exact
model. The identified model also predicts the torques of the exact model's evaluation run
(held out: another motion). The 2R is identified once more with encoder noise in the plant.
Then the adaptive law on the 2R's fast case ten times over, pass by pass against computed
torque with the prior, with its estimates over time. Same core objects as the stack.
"""
from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from robot_control.core.identification import identify, parameter_names, stack_regressor, step_midpoints
from robot_control.core.model import RobotModel
from robot_control.core.plant import EncoderNoise
from robot_control.core.simulate import SimResult, simulate
from robot_control.params.config import build_law, build_model, build_trajectory, load_params
from robot_control.params.schema import value

__all__ = ['ROBOTS', 'PRIOR_ERROR', 'NOISE', 'identify_offline', 'adaptive_passes',
           'run_identification_study', 'format_identification_study']

#: robot: (params file under config/, evaluation case); each file has an `excitation` case
ROBOTS = {'lecture_2r': ('lecture_2r', 'fast'), 'five_axis': ('five_axis', 'experiment'),
          'panda': ('panda', 'via_fast')}
PRIOR_ERROR = (0.10, 0.05)       # the controller prior: masses +10 %, CG offsets +5 %
#: the 2R's noisy row: Gaussian encoder noise (rad, rad/s), and identify's --smooth window
NOISE = EncoderNoise(position_stddev=1e-4, velocity_stddev=2e-3, seed=1)
NOISE_SMOOTH = 21
ADAPTIVE = ('lecture_2r', 'fast_x10', 10)   # params file under config/, case, passes
ESTIMATE_EVERY = 10              # steps between the estimates kept for the figure


def _config(config: str | Path) -> Path:
    from robot_control.studies.study import config_path
    return Path(config) if str(config).endswith('.yaml') else config_path(str(config), None)


def _setup(config: str | Path) -> tuple[Path, dict[str, Any], RobotModel, RobotModel, float, int]:
    """The params file, its params, the true arm, the +10 %/+5 % prior, the rate and substeps."""
    path = _config(config)
    params = load_params(path)
    true = build_model(params)
    return (path, params, true, true.perturbed(*PRIOR_ERROR), float(value(params, 'plant.rate_hz')),
            int(value(params, 'plant.substeps')))


def _max_tip(r: SimResult) -> float:
    return float(np.max(np.linalg.norm(r.tip - r.tip_d, axis=1))) if r.tip is not None else float('nan')


def _tip_error(r: SimResult) -> list[float]:
    return np.linalg.norm(r.tip - r.tip_d, axis=1).tolist() if r.tip is not None else []


def _residual_percent(model: RobotModel, theta: np.ndarray, run: SimResult, dt: float) -> float:
    """RMS of the torque the parameters predict against the torque a run applied, in % of its peak."""
    q, qd, qdd, tau = step_midpoints(run.q, run.qd, run.tau, dt)
    err = (stack_regressor(model, q, qd, qdd) @ theta).reshape(-1, model.dof) - tau
    return float(100.0 * np.sqrt(np.mean(err ** 2)) / np.max(np.abs(tau)))


def identify_offline(config: str | Path, case: str, noise: EncoderNoise | None = None,
                     window: int = 0) -> dict[str, Any]:
    """The excitation run, its identification, and the evaluation case with each model
    (`config`: a params file, or a name under config/)."""
    config, params, true, prior, rate, substeps = _setup(config)
    excitation = build_trajectory(params, true, 'excitation')
    t0 = time.perf_counter()
    run = simulate(true, build_law(params, prior, 'computed_torque'), excitation, rate_hz=rate,
                   substeps=substeps, noise=noise)
    t1 = time.perf_counter()
    ident = identify(prior, *step_midpoints(run.q, run.qd, run.tau, 1.0 / rate, window))
    t2 = time.perf_counter()
    evaluation = build_trajectory(params, true, case)
    tracking, tip_error = {}, {}
    for name, model in (('prior', prior), ('identified', ident.model), ('exact', true)):
        r = simulate(true, build_law(params, model, 'computed_torque'), evaluation, rate_hz=rate,
                     substeps=substeps)
        if r.saturations:
            raise RuntimeError(f'identification study: {config} {case} with the {name} model saturated')
        tracking[name], tip_error[name] = _max_tip(r), _tip_error(r)
        held_out = r
    return {
        'config': str(config), 'case': case, 'dof': true.dof, 'rate_hz': rate,
        'noise': None if noise is None else {'position_stddev': noise.position_stddev,
                                             'velocity_stddev': noise.velocity_stddev, 'seed': noise.seed},
        'smooth': window, 'samples': len(run.t) - 1, 'excitation_saturations': run.saturations,
        'excitation_condition': float(excitation.condition),
        'base_parameters': ident.base.rank, 'parameters': 12 * true.dof,
        'condition': float(ident.condition),
        'residual_percent': float(100.0 * np.max(ident.residual_rms / ident.peak_torque)),
        'held_out_residual_percent': {
            'prior': _residual_percent(prior, prior.dynamic_parameters(), held_out, 1.0 / rate),
            'identified': _residual_percent(prior, ident.theta, held_out, 1.0 / rate)},
        'max_tip_error': tracking, 'tip_error': tip_error, 't': held_out.t.tolist(),
        'excitation_s': round(t1 - t0, 2), 'identify_s': round(t2 - t1, 2),
    }


def adaptive_passes(config: str | Path = ADAPTIVE[0], case: str = ADAPTIVE[1],
                    passes: int = ADAPTIVE[2]) -> dict[str, Any]:
    """Max tip error per pass of the repeated case, adaptive against computed torque (both from
    the prior), and the adaptive law's estimates over time (every ESTIMATE_EVERY steps)."""
    from robot_control.core.identification import is_physically_consistent
    config, params, true, prior, rate, substeps = _setup(config)
    trajectory = build_trajectory(params, true, case)
    law = build_law(params, prior, 'adaptive_computed_torque')
    estimates: list[np.ndarray] = []
    torque = law.torque

    def watched(*args: Any) -> np.ndarray:
        out = torque(*args)
        estimates.append(law.estimate())   # type: ignore[attr-defined]
        return out
    law.torque = watched   # type: ignore[method-assign]
    out: dict[str, Any] = {'config': str(config), 'case': case, 'passes': passes, 'rate_hz': rate}
    for name, which in (('adaptive_computed_torque', law), ('computed_torque',
                                                             build_law(params, prior, 'computed_torque'))):
        r = simulate(true, which, trajectory, rate_hz=rate, substeps=substeps)
        err = np.linalg.norm(r.tip - r.tip_d, axis=1)
        steps = (len(err) - 1) // passes
        out[name] = {'per_pass': [float(err[k * steps:(k + 1) * steps + 1].max()) for k in range(passes)],
                     'saturations': r.saturations}
    theta = np.array(estimates)
    names = parameter_names(true)
    exact = true.dynamic_parameters()
    kept = [i for i, nm in enumerate(names) if nm.split('.')[1] in ('m', 'mcx')]
    out['estimates'] = {
        't': (np.arange(len(theta))[::ESTIMATE_EVERY] / rate).tolist(),
        'names': [names[i] for i in kept], 'exact': exact[kept].tolist(),
        'prior': prior.dynamic_parameters()[kept].tolist(),
        'values': theta[::ESTIMATE_EVERY][:, kept].tolist(),
        'consistent_every_step': bool(all(is_physically_consistent(th, true.dof) for th in theta)),
    }
    return out


def run_identification_study(robots: Sequence[str] = tuple(ROBOTS), out: str | Path | None = None,
                             adaptive: bool = True, noise: bool = True) -> dict[str, Any]:
    """Every robot's identification (and the 2R's with noise), the adaptive passes; with `out`,
    identification.json and the figures there."""
    unknown = [r for r in robots if r not in ROBOTS]
    if unknown or not robots:
        raise ValueError(f'identification study: robots from {", ".join(ROBOTS)}, got {list(robots)}')
    t0 = time.perf_counter()
    rows = {r: identify_offline(*ROBOTS[r]) for r in robots}
    if noise and 'lecture_2r' in robots:
        rows['lecture_2r_noisy'] = identify_offline(*ROBOTS['lecture_2r'], noise=NOISE, window=NOISE_SMOOTH)
    result: dict[str, Any] = {
        'study': 'identification', 'prior_error': {'mass': PRIOR_ERROR[0], 'com': PRIOR_ERROR[1]},
        'robots': rows, 'adaptive': adaptive_passes() if adaptive else None, 'plots': []}
    result['wall_s'] = round(time.perf_counter() - t0, 1)
    if out is not None:
        from robot_control.studies.plotting import plot_identification, save_study
        save_study(result, out, plot_identification, 'identification')
    return result


def format_identification_study(result: Mapping[str, Any]) -> str:
    """One row per robot: the identification and max tip error with each model; the passes."""
    head = ('robot', 'samples', 'condition', 'base', 'held-out residual', 'tip error: prior', 'identified',
            'exact')
    rows = [head]
    for name, r in result['robots'].items():
        tip, held = r['max_tip_error'], r['held_out_residual_percent']
        rows.append((name, str(r['samples']), f"{r['excitation_condition']:.3g}",
                     f"{r['base_parameters']}/{r['parameters']}",
                     f"{held['identified']:.3g} % (prior {held['prior']:.3g} %)",
                     f"{tip['prior']:.3e}", f"{tip['identified']:.3e}", f"{tip['exact']:.3e}"))
    width = [max(len(r[c]) for r in rows) for c in range(len(head))]
    lines = [f"Identification study: prior masses +{result['prior_error']['mass']:.0%}, CG offsets "
             f"+{result['prior_error']['com']:.0%}; max tip error (m) on each robot's evaluation case",
             '', *('  '.join(c.ljust(w) for c, w in zip(r, width, strict=True)).rstrip() for r in rows)]
    noisy = result['robots'].get('lecture_2r_noisy')
    if noisy:
        n = noisy['noise']
        lines.append(f"lecture_2r_noisy: encoder noise {n['position_stddev']:g} rad, "
                     f"{n['velocity_stddev']:g} rad/s (seed {n['seed']}), identified with --smooth "
                     f"{noisy['smooth']}")
    a = result.get('adaptive')
    if a:
        lines += ['', f"Adaptive computed torque, {a['config']} case {a['case']}: max tip error per pass (m)"]
        for law in ('computed_torque', 'adaptive_computed_torque'):
            lines.append(f"  {law:26s} " + ' '.join(f'{x:.2e}' for x in a[law]['per_pass'])
                         + f"   (saturated steps {a[law]['saturations']})")
        consistent = a['estimates']['consistent_every_step']
        lines.append(f'  estimate physically consistent at every step: {consistent}')
    lines.append(f"wall {result['wall_s']:.1f} s")
    if result.get('plots'):
        lines.append('plots: ' + ', '.join(result['plots']) + f"; numbers: {result.get('json', '')}")
    return '\n'.join(lines)

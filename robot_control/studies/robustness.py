"""Robustness study: how each law's tracking degrades as the controller's model gets worse.

The lecture argues that model-based laws (computed torque, feed-forward) track far better
than PD as long as the model is good, and degrade with the model error. Here that is
measured on its 2R fast case (offline, sampled 200 Hz): at each uncertainty level u, `runs`
seeded random estimates, each link's mass and CG offset off by its own factor 1 + U(-u, u),
and the max tip error of every law on each. Level 0 is the exact model.

Every run of a law is simulated at once (`simulate_batch` on `PlanarTwoLinkBatch`), except
the adaptive law's (an estimate per run), which runs one at a time;
`method='serial'` runs the same perturbations one at a time through Pinocchio, as the
benchmark's baseline. The two agree number for number except on runs that saturate, where
the loop is unstable. See docs/studies.md (the robustness study, batching).
"""
from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from robot_control.core.batch import PlanarTwoLinkBatch
from robot_control.core.model import ChainDescription, RobotModel
from robot_control.core.simulate import BatchResult, SimResult, simulate, simulate_batch
from robot_control.core.trajectory import Trajectory
from robot_control.params.config import build_law, build_model, build_trajectory, load_params
from robot_control.params.schema import value

__all__ = ['LAWS', 'BATCHED_LAWS', 'LEVELS', 'Setup', 'setup', 'draw_errors', 'estimates', 'run_batched',
           'run_serial',
           'run_robustness', 'format_robustness']

#: The laws with a batched form (PlanarTwoLinkBatch); the adaptive law keeps an estimate per
#: run, and runs one run at a time with either method.
BATCHED_LAWS = ('pd', 'pd_gravity', 'feedforward', 'computed_torque', 'cartesian_computed_torque')
LAWS = (*BATCHED_LAWS, 'adaptive_computed_torque')
LEVELS = (0.0, 0.05, 0.10, 0.15, 0.20, 0.25, 0.30)
METHODS = ('batched', 'serial')

PERTURBATION = ('each link: mass and CG inertia x (1 + U(-u, u)), CG offset x (1 + U(-u, u)), drawn '
                'independently per link and run, the same directions at every level (common random numbers); '
                'the payload mass with the last link; kinematics exact')


@dataclass(frozen=True)
class Setup:
    """The true arm, the case and the simulator settings, from the params file."""

    params: dict[str, Any]
    true: RobotModel
    trajectory: Trajectory
    case: str
    rate_hz: float
    substeps: int

    @property
    def description(self) -> ChainDescription:
        if self.true.description is None:
            raise ValueError('robustness: needs a YAML chain (masses and CG offsets to perturb)')
        return self.true.description


def setup(config: str | Path, case: str = 'fast') -> Setup:
    params = load_params(config)
    true = build_model(params)
    return Setup(params, true, build_trajectory(params, true, case), case,
                 float(value(params, 'plant.rate_hz')), int(value(params, 'plant.substeps')))


def draw_errors(level: float, runs: int, links: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Mass and CG errors (runs, links), uniform in [-level, level].

    Common random numbers: draw r is the same direction U(-1, 1) at every level, scaled by
    the level, so the curves against the level show the law, not the luck of the draws
    (with independent draws, 30 a level, the median was not monotone). Run r's direction
    depends only on the seed, not on `runs` or on the other levels.
    """
    if not (0.0 <= level < 1.0):
        raise ValueError(f'robustness: uncertainty levels must be fractions in [0, 1), got {level}')
    u = np.random.default_rng(int(seed)).uniform(-1.0, 1.0, (runs, 2, links))
    return level * u[:, 0], level * u[:, 1]


def estimates(desc: ChainDescription, mass: np.ndarray, com: np.ndarray) -> list[ChainDescription]:
    """One controller model per row of the errors."""
    return [desc.perturbed(m, c, 1.0) for m, c in zip(mass, com, strict=True)]


def run_batched(s: Setup, law: str, models: Sequence[ChainDescription]) -> BatchResult:
    """Every model's run of `law` (one of BATCHED_LAWS) at once."""
    if law not in BATCHED_LAWS:
        raise ValueError(f'robustness: {law} has no batched form (laws: {", ".join(BATCHED_LAWS)})')
    batch = build_law(s.params, PlanarTwoLinkBatch(models), law)
    return simulate_batch(PlanarTwoLinkBatch.of(s.description), batch, s.trajectory, rate_hz=s.rate_hz,
                          substeps=s.substeps, feedforward=law == 'feedforward')


def run_serial(s: Setup, law: str, model: ChainDescription) -> SimResult:
    """One run through Pinocchio and `simulate`, as the study runs a case."""
    one = build_law(s.params, RobotModel.from_description(model), law)
    return simulate(s.true, one, s.trajectory, rate_hz=s.rate_hz, mode='sampled', substeps=s.substeps,
                    feedforward=law == 'feedforward')


def _serial_max_tip(s: Setup, law: str, models: Sequence[ChainDescription]) -> tuple[np.ndarray, np.ndarray]:
    from robot_control.results.analysis import sim_run_data, tracking_summary
    tips, sats = [], []
    for m in models:
        r = run_serial(s, law, m)
        tips.append(tracking_summary(sim_run_data(r, list(s.true.joint_names)))['max_tip_error'])
        sats.append(r.saturations)
    return np.array(tips), np.array(sats)


def _stats(e: np.ndarray, sat: np.ndarray) -> dict[str, Any]:
    return {'median': float(np.median(e)), 'mean': float(np.mean(e)), 'worst': float(np.max(e)),
            'best': float(np.min(e)), 'p90': float(np.percentile(e, 90)),
            'saturated_runs': int(np.count_nonzero(sat)), 'max_tip_error': e.tolist()}


def run_robustness(config: str | Path, levels: Sequence[float] = LEVELS, runs: int = 30, seed: int = 0,
                   laws: Sequence[str] = LAWS, case: str = 'fast', out: str | Path | None = None,
                   method: str = 'batched') -> dict[str, Any]:
    """Max tip error per law, level and draw; with `out`, robustness.json and robustness.png there."""
    laws, levels = list(dict.fromkeys(laws)), sorted(dict.fromkeys(float(u) for u in levels))
    if method not in METHODS or not laws or set(laws) - set(LAWS) or not levels or runs < 1:
        raise ValueError(f'robustness: need laws from {", ".join(LAWS)} (got {laws}), a method of '
                         f'{", ".join(METHODS)} (got {method!r}), levels and runs >= 1 (got {runs})')
    s = setup(config, case)
    desc = s.description
    draws = [draw_errors(u, runs, len(desc.joints), seed) for u in levels]
    models = [m for mass, com in draws for m in estimates(desc, mass, com)]   # level-major
    t0 = time.perf_counter()
    per_law: dict[str, Any] = {}
    for law in laws:
        if method == 'batched' and law in BATCHED_LAWS:
            res = run_batched(s, law, models)
            tips, sats = res.max_tip_error, res.saturations
        else:
            tips, sats = _serial_max_tip(s, law, models)
        per_law[law] = {f'{u:g}': _stats(tips[i * runs:(i + 1) * runs], sats[i * runs:(i + 1) * runs])
                        for i, u in enumerate(levels)}
    wall = time.perf_counter() - t0
    total = len(models) * len(laws)
    result: dict[str, Any] = {
        'study': 'robustness', 'config': str(config), 'case': case, 'rate_hz': s.rate_hz,
        'substeps': s.substeps, 'levels': levels, 'runs_per_level': runs, 'seed': seed,
        'perturbation': PERTURBATION, 'method': method,
        'batching': ('vectorised across runs (closed-form 2R dynamics in numpy), one process'
                     + ('; the adaptive law one run at a time (Pinocchio)'
                        if set(laws) - set(BATCHED_LAWS) else ''))
        if method == 'batched' else 'one run at a time (Pinocchio)',
        'metric': 'max over the case of |x_d - x| at the tip (m), sampled 200 Hz ZOH',
        'runs': total, 'wall_s': round(wall, 2), 'runs_per_s': round(total / wall, 1),
        'errors': {m: {'mass': ma.tolist(), 'com': co.tolist()} for m, (ma, co) in
                   zip((f'{u:g}' for u in levels), draws, strict=True)},
        'laws': per_law, 'plots': [],
    }
    if out is not None:
        from robot_control.studies.plotting import plot_robustness, save_study
        save_study(result, out, plot_robustness, 'robustness')
    return result


def format_robustness(result: Mapping[str, Any]) -> str:
    """Median / worst max tip error (m) per level (rows) and law (columns)."""
    laws = list(result['laws'])
    head = ['level'] + laws
    rows = [[f'{u:.0%}'] + [f"{result['laws'][law][f'{u:g}']['median']:.2e} / "
                             f"{result['laws'][law][f'{u:g}']['worst']:.2e}" for law in laws]
            for u in result['levels']]
    widths = [max(len(r[i]) for r in rows + [head]) for i in range(len(head))]
    lines = [f"Robustness study ({result['config']}, case {result['case']}, {result['runs_per_level']} draws "
             f"per level, seed {result['seed']}): max tip error, median / worst (m)",
             f"perturbation: {result['perturbation']}",
             '', '  '.join(h.rjust(w) for h, w in zip(head, widths, strict=True))]
    lines += ['  '.join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    sat = {law: {lv: v['saturated_runs'] for lv, v in per.items() if v['saturated_runs']}
           for law, per in result['laws'].items()}
    sat = {k: v for k, v in sat.items() if v}
    lines += ['', f'runs that saturated (level: runs): {sat}' if sat else 'runs that saturated: none',
              f"{result['runs']} runs in {result['wall_s']:.1f} s ({result['batching']})"]
    if result.get('plots'):
        lines.append('plot: ' + ', '.join(result['plots']) + f"; numbers: {result.get('json', '')}")
    return '\n'.join(lines)

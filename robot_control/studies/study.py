"""The lecture's planar 2R study, offline: every case in both simulation modes, next to
the values the lecture reports.

Cases (NPTEL "Control of multi-link manipulators", simulation results section):
``pd_fast`` / ``pd_slow`` (PD, 2 s and 120 s motions), ``feedforward_exact_fast``,
``computed_torque_uncertain_fast`` (model masses off by 10 %, CG offsets by 5 %) and
``cartesian_uncertain_fast`` (same model error).

Modes: ``sampled`` is the 200 Hz zero-order hold the ROS stack runs (a lockstep stack run
matches it bit for bit); ``continuous`` evaluates the law inside the integrator, as the
lecture's simulations did: only it can reach the lecture's 1e-10 m feed-forward error.

Link 2 of the robot is not given in the lecture: its values are our ASSUMPTION
(config/lecture_2r.yaml), and every table and figure says so. See docs/studies.md.
"""
from __future__ import annotations

import copy
import multiprocessing
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from robot_control.core.simulate import MODES

__all__ = ['run_study', 'format_table', 'CASES', 'REPORTED', 'ASSUMPTION', 'MODE_NOTES', 'lecture_reported']

STUDIES = ('lecture_2r',)

ASSUMPTION = ('link 2 (l2=1, r2=0.4, m2=8, Izz=8/12) is ASSUMED; '
              'sampled = 200 Hz zero-order hold as on the ROS stack; '
              'continuous = controller inside the integrator, as in the lecture')

MODE_NOTES = {
    'sampled': 'torque computed at the control rate and held (zero-order hold), as on the ROS stack',
    'continuous': 'law evaluated inside the integrator (DOP853, rtol=atol=1e-12), as in the lecture',
}

#: Model error of the lecture's uncertain cases (cases.yaml: planar_2r.uncertainty).
UNCERTAINTY = {'mass': 0.10, 'com': 0.05}

#: The lecture's reported values, read from its text and plots (approximate; docs/studies.md).
REPORTED: dict[str, dict[str, float]] = {
    'pd_fast': {'max_joint_error': 0.03, 'max_tip_error': 0.023, 'max_torque_joint1': 225.0},
    'pd_slow': {'max_joint_error': 0.02, 'max_tip_error': 0.016, 'max_torque_joint1': 145.0},
    'feedforward_exact_fast': {'max_tip_error': 1.0e-10},   # continuous-time simulation
    'computed_torque_uncertain_fast': {'max_tip_error': 1.0e-4},
    'cartesian_uncertain_fast': {'max_tip_error': 1.0e-4},
}


#: name -> law, trajectory case, model error (None: exact), feed-forward setpoints, description
CASES: dict[str, dict[str, Any]] = {
    'pd_fast': {'law': 'pd', 'case': 'fast', 'model_error': None, 'feedforward': False,
                'description': 'PD, fast (2 s)'},
    'pd_slow': {'law': 'pd', 'case': 'slow', 'model_error': None, 'feedforward': False,
                'description': 'PD, slow (120 s)'},
    'feedforward_exact_fast': {'law': 'feedforward', 'case': 'fast', 'model_error': None, 'feedforward': True,
                               'description': 'feed-forward, exact model, fast'},
    'computed_torque_uncertain_fast': {'law': 'computed_torque', 'case': 'fast', 'model_error': UNCERTAINTY,
                                       'feedforward': False,
                                       'description': 'computed torque, 10 % mass / 5 % CG error, fast'},
    'cartesian_uncertain_fast': {'law': 'cartesian_computed_torque', 'case': 'fast',
                                 'model_error': UNCERTAINTY,
                                 'feedforward': False,
                                 'description': 'Cartesian computed torque, 10 % / 5 % error, fast'},
}

#: Cases of the comparison figure (fast motion, log-scale errors).
COMPARE = ('pd_fast', 'feedforward_exact_fast', 'computed_torque_uncertain_fast')


def lecture_reported() -> tuple[dict[str, dict[str, float]], str]:
    """The lecture's reported values and where they are written down."""
    return copy.deepcopy(REPORTED), 'the lecture (docs/studies.md)'


def config_path(name: str, config: str | Path | None) -> Path:
    if config is not None:
        return Path(config)
    local = Path('config') / f'{name}.yaml'
    if local.is_file():
        return local
    return Path(__file__).resolve().parents[2] / 'config' / f'{name}.yaml'


def _metrics(summary: Mapping[str, Any]) -> dict[str, Any]:
    keep = ('steps', 'max_joint_error', 'max_joint_error_per_joint', 'rms_joint_error_per_joint',
            'max_tip_error', 'max_tip_error_x', 'max_tip_error_y', 'peak_torque', 'rms_torque')
    return {k: summary[k] for k in keep if k in summary}


def _run_case(task: tuple[str, str, str, str | None, str | None]
              ) -> tuple[str, str, dict[str, Any], Any, list[str]]:
    """One case in one mode (a Pool worker): metrics, the RunData, and its PNGs (and its bag)."""
    name, mode, config, out, bags = task
    from robot_control.core.simulate import simulate
    from robot_control.params.config import (
        build_law,
        build_model,
        build_trajectory,
        estimate_model,
        load_params,
    )
    from robot_control.params.schema import value
    from robot_control.results.analysis import sim_run_data, tracking_summary
    spec = CASES[name]
    params = load_params(config)
    true = build_model(params)
    err = spec['model_error'] or {'mass': 0.0, 'com': 0.0}
    estimate = estimate_model(params, true, mass=err['mass'], com=err['com'])
    law = build_law(params, estimate, spec['law'])
    traj = build_trajectory(params, true, spec['case'])
    rate = float(value(params, 'plant.rate_hz'))
    substeps = int(value(params, 'plant.substeps'))
    t0 = time.perf_counter()
    res = simulate(true, law, traj, rate_hz=rate, mode=mode, substeps=substeps,
                   feedforward=spec['feedforward'])
    wall = time.perf_counter() - t0
    joints = list(params.get('robot', {}).get('joints') or [f'joint{j + 1}' for j in range(true.dof)])
    run = sim_run_data(res, joints, label=f"{spec['description']} ({mode})")   # the title's names
    metrics = _metrics(tracking_summary(run))
    metrics.update({'saturations': int(res.saturations), 'rate_hz': rate, 'duration_s': float(res.t[-1]),
                    'wall_s': round(wall, 2)})
    if bags is not None and mode == 'sampled':   # the stack's layout: sampled runs only
        from robot_control.params.config import robot_description_text
        from robot_control.ros.offline_bag import write_offline_bag
        bag = write_offline_bag(Path(bags) / f'{name}_{mode}', res, joints,
                                robot_description_text(params, true),
                                {'law': spec['law'], 'case': spec['case'], 'model_error': err})
        metrics['bag'] = str(bag)
    paths: list[str] = []
    if out is not None:
        from robot_control.studies.plotting import context_text, plot_runs
        paths = [str(p) for p in plot_runs([run], out, title=spec['description'], prefix=f'{name}_{mode}',
                                           context=context_text(mode, rate_hz=rate))]
    return name, mode, metrics, run, paths


def _workers(n_tasks: int, workers: int | None) -> int:
    """The given count, or up to 2 for the CPUs left idle (the 1-minute load average taken off
    the CPU count): a pool on a busy machine only adds its start-up to the others' contention."""
    if workers is None:
        cpus = os.cpu_count() or 1
        idle = cpus - (os.getloadavg()[0] if hasattr(os, 'getloadavg') else 0.0)
        workers = min(2, cpus, max(1, int(idle + 0.5)))
    return max(1, min(int(workers), n_tasks))


def run_study(name: str = 'lecture_2r', modes: Sequence[str] = MODES, out: str | Path | None = None,
              config: str | Path | None = None, cases: Sequence[str] | None = None,
              workers: int | None = None, bags: str | Path | None = None) -> dict[str, Any]:
    """Run the study's cases in each mode; per-case PNGs and a comparison figure go to `out`.

    `cases` limits the run to some of CASES (default: all); `workers` processes run the
    cases (default: up to 2, as many as the CPUs the load average leaves idle). `bags`: a
    folder (it must not exist) for a bag of each sampled run, in the stack's layout
    (ros.offline_bag), so that Foxglove shows a lecture case without the stack.
    """
    if name not in STUDIES:
        raise ValueError(f'study: unknown study {name!r}; expected one of {", ".join(STUDIES)}')
    modes = tuple(dict.fromkeys(modes))
    bad = [m for m in modes if m not in MODES]
    if bad or not modes:
        raise ValueError(f'study: modes must be some of {", ".join(MODES)}, got {list(modes)}')
    names = list(CASES) if cases is None else list(dict.fromkeys(cases))
    unknown = [c for c in names if c not in CASES]
    if unknown or not names:
        raise ValueError(f'study: unknown case(s) {unknown}; expected some of {", ".join(CASES)}')
    cfg = config_path(name, config)
    from robot_control.params.config import load_params
    from robot_control.params.schema import value
    params = load_params(cfg)  # a bad config fails here, with its ConfigError, before any worker starts
    sign = float(value(params, 'controller.model_error.sign', (int, float)))
    rate = float(value(params, 'plant.rate_hz'))
    bags_dir = None if bags is None else Path(bags)
    if bags_dir is not None:
        if bags_dir.exists():
            raise ValueError(f'study: --bags {bags_dir} exists; not overwriting bags')
        if 'sampled' not in modes:
            raise ValueError('study: --bags needs the sampled mode (the stack\'s layout)')
        bags_dir.mkdir(parents=True)
    out_dir = None if out is None else Path(out)
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
    reported, source = lecture_reported()

    # longest first (slow motion, then continuous mode), so two workers finish together
    def cost(task: tuple[str, str, str, str | None, str | None]) -> float:
        return (60.0 if CASES[task[0]]['case'] == 'slow' else 1.0) * (3.0 if task[1] == 'continuous' else 1.0)
    tasks = sorted(((c, m, str(cfg), None if out_dir is None else str(out_dir),
                     None if bags_dir is None else str(bags_dir)) for c in names for m in modes),
                   key=cost, reverse=True)
    t0 = time.perf_counter()
    n = _workers(len(tasks), workers)
    if n == 1:
        done = [_run_case(t) for t in tasks]
    else:
        with multiprocessing.get_context('spawn').Pool(n) as pool:
            done = list(pool.imap_unordered(_run_case, tasks, chunksize=1))

    result: dict[str, Any] = {
        'study': name, 'config': str(cfg), 'modes': list(modes), 'assumption': ASSUMPTION,
        'mode_notes': {m: MODE_NOTES[m] for m in modes}, 'reported_source': source,
        'uncertainty': {**UNCERTAINTY, 'sign': sign}, 'cases': {}, 'plots': [],
    }
    runs: dict[tuple[str, str], Any] = {}
    for c in names:
        spec = CASES[c]
        result['cases'][c] = {'description': spec['description'], 'law': spec['law'],
                              'trajectory_case': spec['case'],
                              'model_error': dict(spec['model_error'] or {'mass': 0.0, 'com': 0.0}),
                              'feedforward': spec['feedforward'], 'reported': reported.get(c, {}),
                              'results': {}}
    for c, m, metrics, run, paths in sorted(done, key=lambda d: (names.index(d[0]), modes.index(d[1]))):
        result['cases'][c]['results'][m] = metrics
        result['plots'] += paths
        runs[(c, m)] = run
    if out_dir is not None:
        result['plots'] += [str(p) for p in _comparison(runs, modes, out_dir, rate)]
    result['wall_s'] = round(time.perf_counter() - t0, 1)
    result['workers'] = n
    return result


def _comparison(runs: Mapping[tuple[str, str], Any], modes: Sequence[str], out: Path,
                rate_hz: float) -> list[Path]:
    from robot_control.studies.plotting import LINK2_ASSUMED, mode_text, plot_error_comparison
    colors = {'pd_fast': 'tab:red', 'feedforward_exact_fast': 'tab:green',
              'computed_torque_uncertain_fast': 'tab:blue'}
    short = {'pd_fast': 'PD', 'feedforward_exact_fast': 'feed-forward, exact',
             'computed_torque_uncertain_fast': 'computed torque, 10 %/5 % error'}
    picked, styles = [], []
    for c in COMPARE:
        for m in modes:
            if (c, m) in runs:
                run = copy.copy(runs[(c, m)])
                run.label = f'{short[c]} ({m})'
                picked.append(run)
                styles.append({'color': colors[c], 'linestyle': '-' if m == 'sampled' else '--'})
    if not picked:
        return []
    context = ' / '.join(mode_text(m, rate_hz) for m in modes) + f'; {LINK2_ASSUMED}'
    return plot_error_comparison(picked, out, log=True, title='PD vs computed torque, fast motion (2 s)',
                                 context=context, name='compare_pd_vs_computed_torque_fast', styles=styles)


def _num(v: Any, kind: str) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return '-'
    if kind == 'tau':
        return f'{v:.1f}'
    return f'{v:.3e}'


def _reported_str(v: Any) -> str:
    if v is None:
        return '-'
    return f'{v:g}'


_ROWS = (
    # label, metric key (or (key, index)), reported key, kind
    ('max |e_q| (rad)', 'max_joint_error', 'max_joint_error', 'err'),
    ('max |e_x| (m)', 'max_tip_error_x', None, 'err'),
    ('max |e_y| (m)', 'max_tip_error_y', None, 'err'),
    ('max tip error (m)', 'max_tip_error', 'max_tip_error', 'err'),
    ('peak |tau1| (N m)', ('peak_torque', 0), 'max_torque_joint1', 'tau'),
    ('peak |tau2| (N m)', ('peak_torque', 1), None, 'tau'),
)


def _metric(results: Mapping[str, Any], key: Any) -> Any:
    if isinstance(key, tuple):
        seq = results.get(key[0])
        return seq[key[1]] if seq is not None and len(seq) > key[1] else None
    return results.get(key)


def format_table(result: Mapping[str, Any]) -> str:
    """case | lecture reported | ours sampled | ours continuous, with the assumption on top."""
    modes = [m for m in MODES if m in result.get('modes', MODES)]
    head = ['case', 'quantity', 'lecture reported'] + [f'ours {m}' for m in modes]
    rows: list[list[str]] = []
    for c, entry in result['cases'].items():
        first = True
        for label, key, rkey, kind in _ROWS:
            rep = entry.get('reported', {}).get(rkey) if rkey else None
            ours = [_num(_metric(entry['results'].get(m, {}), key), kind) for m in modes]
            rows.append([c if first else '', label, _reported_str(rep)] + ours)
            first = False
    widths = [max(len(r[i]) for r in rows + [head]) for i in range(len(head))]

    def line(cells: Sequence[str]) -> str:
        return '  '.join(s.ljust(w) if i < 2 else s.rjust(w) for i,
                         (s, w) in enumerate(zip(cells, widths, strict=True))).rstrip()

    unc = result.get('uncertainty', UNCERTAINTY)
    sg = '-' if unc.get('sign', 1.0) < 0 else '+'
    out = [f"Lecture 2R study ({result.get('study', '')}, config {result.get('config', '')})",
           result.get('assumption', ASSUMPTION),
           "lecture values: read from its text and plots, approximate (source: "
           f"{result.get('reported_source', '')})",
           f"uncertain cases: controller model masses {sg}{unc['mass']:.0%}, CG offsets "
           f"{sg}{unc['com']:.0%}; "
           "the lecture's 1e-10 m feed-forward result is continuous-time",
           '', line(head), line(['-' * w for w in widths])]
    prev = None
    for r in rows:
        if r[0] and prev is not None:
            out.append('')
        out.append(line(r))
        prev = r
    sat = {f'{c}/{m}': v['saturations'] for c, e in result['cases'].items() for m, v in e['results'].items()
           if v.get('saturations')}
    out.append('')
    out.append(f'saturated steps: {sat}' if sat else 'saturated steps: none')
    if 'wall_s' in result:
        out.append(f"wall time {result['wall_s']:.1f} s ({result.get('workers', 1)} worker(s)); "
                   f"{len(result.get('plots', []))} PNG(s)")
    return '\n'.join(out)

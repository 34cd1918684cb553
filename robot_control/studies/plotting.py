"""Figures of tracking runs (offline studies and recorded bags), written as PNG files.

One module for `robot-control study` and `robot-control report`. Every function takes a
list of :class:`~robot_control.results.analysis.RunData` (one line per run, labelled with
``run.label``) and an output folder, and returns the paths of the PNGs it wrote.

Titles carry a *context* line: how the runs were produced (``sampled 200 Hz ZOH`` or
``continuous``) and the modelling assumption (``link 2 assumed``), so a figure taken out
of the report still says what it shows. ``log=True`` plots ``|error|`` on a log axis: the
lecture's cases span 1e-2 rad (PD) down to 1e-15 m (feed-forward, exact model, continuous).

Matplotlib runs on the Agg backend: no display is needed or used.
"""
from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import to_rgba  # noqa: E402

from robot_control.params.schema import default  # noqa: E402
from robot_control.results.analysis import RunData, intervals, saturated_rows  # noqa: E402

__all__ = ['mode_text', 'context_text', 'plot_joint_errors', 'plot_tip_errors', 'plot_torques',
           'plot_joint_angles', 'plot_error_comparison', 'plot_runs', 'plot_robustness',
           'plot_identification', 'save_study', 'LAW_TITLES',
           'LINK2_ASSUMED']

#: Short form of the lecture 2R assumption, for figure titles.
LINK2_ASSUMED = 'link 2 assumed'

_DPI = 110
RATE_HZ = float(default('plant.rate_hz'))   # for a title whose run names no rate


def mode_text(mode: str | None, rate_hz: float = RATE_HZ) -> str:
    """How a run was simulated, in words for a title."""
    if mode == 'sampled':
        return f'sampled {rate_hz:g} Hz ZOH'
    if mode == 'continuous':
        return 'continuous (controller inside the integrator)'
    if mode == 'stack':
        return f'ROS 2 stack, sampled {rate_hz:g} Hz ZOH'
    return mode or ''


def context_text(mode: str | None = None, assumption: str | None = LINK2_ASSUMED,
                 rate_hz: float = RATE_HZ) -> str:
    """The second title line: mode and assumption, whichever are given."""
    return '; '.join(p for p in (mode_text(mode, rate_hz), assumption or '') if p)


def _slug(text: str) -> str:
    return re.sub(r'[^A-Za-z0-9_.-]+', '_', text).strip('_') or 'run'


def _check(runs: Sequence[RunData]) -> None:
    if not runs:
        raise ValueError('plotting: no runs to plot')


def _title(fig: plt.Figure, what: str, title: str, context: str) -> None:
    """`what: title` on one line, or, for a title of several lines (a report's runs, one a line),
    `what` and then each line as it is: a run's label is never joined to another's or split."""
    lines = [ln for ln in title.split('\n') if ln]
    head = f'{what}: {lines[0]}' if len(lines) == 1 else '\n'.join([what, *lines])
    fig.suptitle(f'{head}\n{context}' if context else head, fontsize=10)


#: Legend text size (points): legible at the saved size (8 x 6 in at 110 dpi).
LEGEND_SIZE = 9
#: Runs whose lengths differ more than this factor get a note on the time axis.
LENGTH_RATIO_NOTE = 5.0


def length_note(runs: Sequence[RunData]) -> str:
    """'' or a note that the runs differ in length by more than LENGTH_RATIO_NOTE."""
    spans = [float(r.t[-1] - r.t[0]) for r in runs if len(r.t) > 1]
    if len(spans) < 2 or min(spans) <= 0 or max(spans) / min(spans) <= LENGTH_RATIO_NOTE:
        return ''
    return f'note: the runs last {min(spans):.3g} s to {max(spans):.3g} s; the shorter ones end early'


def _styles(runs: Sequence[RunData], styles: Sequence[Mapping[str, Any]] | None) -> list[dict[str, Any]]:
    colors = plt.rcParams['axes.prop_cycle'].by_key()['color']
    out = []
    for i, _ in enumerate(runs):
        st: dict[str, Any] = {'color': colors[i % len(colors)], 'linewidth': 1.2}
        if styles is not None and i < len(styles):
            st.update(styles[i])
        out.append(st)
    return out


def _label(run: RunData, i: int) -> str:
    return run.label or f'run {i + 1}'


def _error_values(e: np.ndarray, log: bool) -> np.ndarray:
    """Signed error, or |error| with exact zeros masked (a log axis cannot show them)."""
    if not log:
        return e
    a = np.abs(e).astype(float)
    a[a == 0.0] = np.nan
    return a


def _finish(fig: plt.Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return path


def _legend(ax: plt.Axes, n: int) -> None:
    if n:
        ax.legend(fontsize=LEGEND_SIZE, loc='best')


def _xlabel(runs: Sequence[RunData]) -> str:
    axis = 'trajectory time (s)' if all(r.time_axis == 'trajectory' for r in runs) else 't (s)'
    note = length_note(runs)
    return f'{axis}\n{note}' if note else axis


def _period(run: RunData) -> float:
    return float(np.median(np.diff(run.t))) if len(run.t) > 1 else 0.005


def _mark_events(axes: Sequence[Any], runs: Sequence[RunData], st: Sequence[Mapping[str, Any]]) -> None:
    """Shade each run's saturated steps (its colour, hatched) and the plant's safe-action
    intervals (grey) on every axis; the first axis carries their legend entries. A rug of ticks
    at the foot of each axis marks every saturated step too: a one-step span is thinner than a
    pixel on a minute-long axis."""
    for i, run in enumerate(runs):
        rows = saturated_rows(run.tau, run.effort_limits)
        sat = intervals(run.t, rows, _period(run))
        for k, ax in enumerate(axes):
            if rows.any():
                ax.plot(run.t[rows], np.full(int(rows.sum()), 0.03), linestyle='none', marker='|',
                        markersize=9, color=st[i]['color'], transform=ax.get_xaxis_transform(),
                        gid='saturation_rug', label='_nolegend_')
            for n, (a, b) in enumerate(sat):
                ax.axvspan(a, b, facecolor=st[i]['color'], alpha=0.18, hatch='//', edgecolor=st[i]['color'],
                           linewidth=0, label=f'{_label(run, i)}: saturated' if k == 0 and n == 0 else None)
            for n, (a, b) in enumerate(run.safe_intervals):
                ax.axvspan(a, b, facecolor='0.4', alpha=0.25, linewidth=0,
                           label=f'{_label(run, i)}: safe action' if k == 0 and n == 0 else None)


#: Line styles of a run's controllers, in the order they first answered.
PHASE_STYLES: tuple[Any, ...] = ('-', '-.', (0, (3, 1, 1, 1)), (0, (6, 2)))


def _line(ax: plt.Axes, run: RunData, y: np.ndarray, label: str, style: Mapping[str, Any],
          legend: bool = True) -> None:
    """One run's curve. A run of several controllers (a switch) draws each one's rows in a line
    style of its own, labelled with its name, and marks each handover with a dotted vertical line."""
    rc = run.row_controller
    if rc is None or len(run.controllers) < 2 or len(np.unique(rc)) < 2:
        ax.plot(run.t, y, label=label, **style)
        return
    order = list(dict.fromkeys(rc.tolist()))   # first to answer first
    for n, c in enumerate(order):
        part = np.where(rc == c, y, np.nan)
        ax.plot(run.t, part, label=f'{label}: {run.controllers[c]}' if legend else '_nolegend_',
                **{**style, 'linestyle': PHASE_STYLES[n % len(PHASE_STYLES)]})
    for n, k in enumerate(np.nonzero(np.diff(rc) != 0)[0] + 1):
        ax.axvline(run.t[k], color=style.get('color'), linestyle=(0, (1, 2)), linewidth=1.2,
                   label=f'{label}: handover' if legend and n == 0 else None)


def _effort_limit_lines(ax: plt.Axes, runs: Sequence[RunData], j: int, labelled: bool) -> None:
    """Dashed lines at +-the effort limit of joint j (each distinct limit once)."""
    limits = sorted({float(r.effort_limits[j]) for r in runs
                     if r.effort_limits is not None and j < len(r.effort_limits)
                     and np.isfinite(r.effort_limits[j])})
    for n, lim in enumerate(limits):
        for sign in (1.0, -1.0):
            ax.axhline(sign * lim, color='tab:red', linestyle='--', linewidth=0.9,
                       label='effort limit' if labelled and n == 0 and sign > 0 else None)


def _joint_names(runs: Sequence[RunData]) -> list[str]:
    dof = max(r.q.shape[1] for r in runs)
    names = list(runs[0].joints) if runs[0].joints and len(runs[0].joints) == dof else []
    return names or [f'joint {j + 1}' for j in range(dof)]


def _joint_figure(runs: Sequence[RunData], styles: Sequence[Mapping[str, Any]] | None
                  ) -> tuple[list[str], list[dict[str, Any]], Any, Any]:
    """Checked runs, joint names, line styles and a figure with one subplot per joint."""
    _check(runs)
    names = _joint_names(runs)
    fig, axes = plt.subplots(len(names), 1, figsize=(8, 2.6 * len(names) + 0.8), sharex=True, squeeze=False)
    return names, _styles(runs, styles), fig, axes


def _finish_joint_figure(fig: Any, axes: Any, runs: Sequence[RunData], heading: str, title: str, context: str,
                         out: str | Path, name: str) -> list[Path]:
    _legend(axes[0, 0], len(runs))
    axes[-1, 0].set_xlabel(_xlabel(runs))
    _title(fig, heading, title, context)
    fig.tight_layout()
    return [_finish(fig, Path(out) / f'{_slug(name)}.png')]


def plot_joint_errors(runs: Sequence[RunData], out: str | Path, *, log: bool = False, title: str = '',
                      context: str = '', name: str = 'joint_errors',
                      styles: Sequence[Mapping[str, Any]] | None = None) -> list[Path]:
    """e_q = q_d - q, one subplot per joint."""
    names, st, fig, axes = _joint_figure(runs, styles)
    for j, ax in enumerate(axes[:, 0]):
        for i, run in enumerate(runs):
            if j < run.q.shape[1]:
                _line(ax, run, _error_values(run.q_d[:, j] - run.q[:, j], log), _label(run, i), st[i], j == 0)
        ax.set_ylabel(f'|e| {names[j]} (rad)' if log else f'e {names[j]} (rad)')
        ax.set_yscale('log' if log else 'linear')
        ax.grid(True, which='both' if log else 'major', alpha=0.3)
    _mark_events(axes[:, 0], runs, st)
    return _finish_joint_figure(fig, axes, runs, 'Joint error q_d - q' + (' (magnitude)' if log else ''),
                                title, context, out, name)


def plot_tip_errors(runs: Sequence[RunData], out: str | Path, *, log: bool = False, title: str = '',
                    context: str = '', name: str = 'tip_errors',
                    styles: Sequence[Mapping[str, Any]] | None = None) -> list[Path]:
    """Tip error x_d - x and y_d - y; runs without tip data are skipped ([] if none has it)."""
    _check(runs)
    pairs = [(i, r) for i, r in enumerate(runs) if r.tip is not None and r.tip_d is not None]
    if not pairs:
        return []
    st = _styles(runs, styles)
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for k, (ax, axis) in enumerate(zip(axes, 'xy', strict=True)):
        for i, run in pairs:
            e = run.tip_d[:, k] - run.tip[:, k]
            _line(ax, run, _error_values(e, log), _label(run, i), st[i], k == 0)
        ax.set_ylabel(f'|e_{axis}| (m)' if log else f'e_{axis} = {axis}_d - {axis} (m)')
        ax.set_yscale('log' if log else 'linear')
        ax.grid(True, which='both' if log else 'major', alpha=0.3)
    _mark_events(axes, [r for _, r in pairs], [st[i] for i, _ in pairs])
    _legend(axes[0], len(pairs))
    axes[-1].set_xlabel(_xlabel(runs))
    _title(fig, 'Tip error' + (' (magnitude)' if log else ''), title, context)
    fig.tight_layout()
    return [_finish(fig, Path(out) / f'{_slug(name)}.png')]


def plot_tip_paths(runs: Sequence[RunData], out: str | Path, *, title: str = '', context: str = '',
                   name: str = 'tip_paths', styles: Sequence[Mapping[str, Any]] | None = None) -> list[Path]:
    """The tip's path, desired (dashed) against actual: in the plane for a planar arm (z constant),
    in 3D otherwise; runs without tip data are skipped ([] if none has it)."""
    _check(runs)
    pairs = [(i, r) for i, r in enumerate(runs) if r.tip is not None and r.tip_d is not None]
    if not pairs:
        return []
    st = _styles(runs, styles)
    planar = all(np.ptp(r.tip[:, 2]) < 1e-9 and np.ptp(r.tip_d[:, 2]) < 1e-9 for _, r in pairs)
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(111) if planar else fig.add_subplot(111, projection='3d')
    for i, run in pairs:
        style = {k: v for k, v in st[i].items() if k not in ('linestyle', 'linewidth')}
        dims = 2 if planar else 3
        ax.plot(*run.tip_d[:, :dims].T, linestyle='--', linewidth=1.0, alpha=0.7,
                label=f'{_label(run, i)}: desired', **style)
        ax.plot(*run.tip[:, :dims].T, linestyle='-', linewidth=1.2, label=f'{_label(run, i)}: actual',
                **style)
    ax.set_xlabel('x (m)')
    ax.set_ylabel('y (m)')
    if planar:
        ax.set_aspect('equal', adjustable='datalim')
        ax.grid(True, alpha=0.3)
    else:
        ax.set_zlabel('z (m)')
    _legend(ax, 2 * len(pairs))
    _title(fig, 'Tip path', title, context)
    fig.tight_layout()
    return [_finish(fig, Path(out) / f'{_slug(name)}.png')]


def plot_torques(runs: Sequence[RunData], out: str | Path, *, title: str = '', context: str = '',
                 name: str = 'torques', styles: Sequence[Mapping[str, Any]] | None = None) -> list[Path]:
    """Commanded joint torques, one subplot per joint; for servo runs (every run's commands
    are position references), the references theta* in rad, without effort limits."""
    names, st, fig, axes = _joint_figure(runs, styles)
    servo = all(r.command_kind == 'reference' for r in runs)
    for j, ax in enumerate(axes[:, 0]):
        for i, run in enumerate(runs):
            if j < run.tau.shape[1]:
                _line(ax, run, run.tau[:, j], _label(run, i), st[i], j == 0)
        if not servo:
            _effort_limit_lines(ax, runs, j, labelled=j == 0)
        ax.set_ylabel(f'theta* {names[j]} (rad)' if servo else f'tau {names[j]} (N m)')
        ax.grid(True, alpha=0.3)
    _mark_events(axes[:, 0], runs, st)
    return _finish_joint_figure(fig, axes, runs, 'Servo reference' if servo else 'Joint torque', title,
                                context,
                                out, name)


def plot_joint_angles(runs: Sequence[RunData], out: str | Path, *, title: str = '', context: str = '',
                      name: str = 'joint_angles',
                      styles: Sequence[Mapping[str, Any]] | None = None) -> list[Path]:
    """Actual q (solid) and desired q_d (dashed, black), one subplot per joint."""
    names, st, fig, axes = _joint_figure(runs, styles)
    for j, ax in enumerate(axes[:, 0]):
        drawn: list[np.ndarray] = []
        for i, run in enumerate(runs):
            if j >= run.q.shape[1]:
                continue
            ax.plot(run.t, run.q[:, j], label=f'{_label(run, i)}: q', **st[i])
            qd = run.q_d[:, j]
            if not any(d.shape == qd.shape and np.allclose(d, qd, atol=1e-9) for d in drawn):
                # one dashed line per distinct desired trajectory (usually one for all runs)
                ax.plot(run.t, qd, linestyle='--', color='k', linewidth=1.0,
                        label='q_d (desired)' if not drawn else f'{_label(run, i)}: q_d (desired)')
                drawn.append(qd)
        ax.set_ylabel(f'{names[j]} (rad)')
        ax.grid(True, alpha=0.3)
    return _finish_joint_figure(fig, axes, runs, 'Joint angle, desired vs actual', title, context, out, name)


def plot_error_comparison(runs: Sequence[RunData], out: str | Path, *, log: bool = True, title: str = '',
                          context: str = '', name: str = 'error_comparison',
                          styles: Sequence[Mapping[str, Any]] | None = None,
                          degrees: bool = False) -> list[Path]:
    """One figure comparing runs: each joint's error (in degrees if `degrees`, as the servo
    study's tables) and the tip error norm (if any run has a tip)."""
    unit, scale = ('deg', 180.0 / np.pi) if degrees else ('rad', 1.0)
    _check(runs)
    names = _joint_names(runs)
    has_tip = any(r.tip is not None and r.tip_d is not None for r in runs)
    rows = len(names) + (1 if has_tip else 0)
    st = _styles(runs, styles)
    fig, axes = plt.subplots(rows, 1, figsize=(9, 2.5 * rows + 1.0), sharex=True, squeeze=False)
    for j in range(len(names)):
        ax = axes[j, 0]
        for i, run in enumerate(runs):
            if j < run.q.shape[1]:
                e = scale * (run.q_d[:, j] - run.q[:, j])
                ax.plot(run.t, _error_values(e, log), label=_label(run, i), **st[i])
        ax.set_ylabel(f'|e| {names[j]} ({unit})' if log else f'e {names[j]} ({unit})')
    if has_tip:
        ax = axes[-1, 0]
        for i, run in enumerate(runs):
            if run.tip is not None and run.tip_d is not None:
                e = np.linalg.norm(run.tip_d - run.tip, axis=1)
                ax.plot(run.t, _error_values(e, log) if log else e, label=_label(run, i), **st[i])
        ax.set_ylabel('tip error |x_d - x| (m)')
    for ax in axes[:, 0]:
        ax.set_yscale('log' if log else 'linear')
        ax.grid(True, which='both' if log else 'major', alpha=0.3)
    _mark_events(axes[:, 0], runs, st)
    axes[0, 0].legend(fontsize=LEGEND_SIZE, loc='upper left', bbox_to_anchor=(1.01, 1.0))
    axes[-1, 0].set_xlabel(_xlabel(runs))
    _title(fig, 'Tracking error' + (' (magnitude, log scale)' if log else ''), title, context)
    fig.tight_layout()
    return [_finish(fig, Path(out) / f'{_slug(name)}.png')]


def plot_runs(runs: Sequence[RunData], out: str | Path, *, log: bool = False, title: str = '',
              context: str = '',
              prefix: str = '', styles: Sequence[Mapping[str, Any]] | None = None) -> list[Path]:
    """All four figures (joint errors, tip errors if any, torques, joint angles) for `runs`."""
    pre = f'{prefix}_' if prefix else ''
    kw: dict[str, Any] = {'title': title, 'context': context, 'styles': styles}
    paths = plot_joint_errors(runs, out, log=log, name=f'{pre}joint_errors', **kw)
    paths += plot_tip_errors(runs, out, log=log, name=f'{pre}tip_errors', **kw)
    paths += plot_torques(runs, out, name=f'{pre}torques', **kw)
    paths += plot_joint_angles(runs, out, name=f'{pre}joint_angles', **kw)
    return paths


#: Law names as the figures write them.
LAW_TITLES = {'pd': 'PD', 'pd_gravity': 'PD + gravity', 'feedforward': 'feed-forward',
              'computed_torque': 'computed torque', 'cartesian_computed_torque': 'Cartesian computed torque',
              'reference_shaping': 'reference shaping (PD-equivalent)',
              'reference_shaping_model': 'reference shaping (model-based)',
              'adaptive_computed_torque': 'adaptive computed torque'}


#: Hatches of the robustness bands, one per law.
BAND_HATCHES = ('//', '\\\\', '..', 'xx', '++')


def plot_robustness(result: Mapping[str, Any], out: str | Path, name: str = 'robustness') -> list[Path]:
    """Max tip error against model uncertainty, per law: the median (line) and a band from
    the median up to the worst case of the draws (log scale)."""
    levels = np.asarray(result['levels'], dtype=float)
    fig, ax = plt.subplots(figsize=(8, 5))
    colors = plt.rcParams['axes.prop_cycle'].by_key()['color']
    for i, (law, per) in enumerate(result['laws'].items()):
        med = np.array([per[f'{u:g}']['median'] for u in levels])
        worst = np.array([per[f'{u:g}']['worst'] for u in levels])
        c = colors[i % len(colors)]
        title = LAW_TITLES.get(law, law)
        # laws whose medians coincide (feed-forward and computed torque at 200 Hz) stay apart by style
        ax.plot(100 * levels, med, marker='osD^v'[i % 5], linestyle=('-', '--', ':', '-.')[i % 4], color=c,
                linewidth=1.5, label=f'{title}: median')
        ax.plot(100 * levels, worst, linestyle=':', color=c, linewidth=0.8)
        # bands overlap: each is a faint fill with a hatch of its own, so that both show where they do
        ax.fill_between(100 * levels, med, worst, facecolor=to_rgba(c, 0.10),
                        edgecolor=to_rgba(c, 0.7), hatch=BAND_HATCHES[i % len(BAND_HATCHES)],
                        linewidth=0.0, label=f'{title}: median to worst')
    ax.set_yscale('log')
    ax.set_xlabel('model uncertainty u: masses and CG offsets each off by up to u (%)')
    ax.set_ylabel('max tip error |x_d - x| (m)')
    ax.grid(True, which='both', alpha=0.3)
    ax.legend(fontsize=LEGEND_SIZE, loc='upper left', bbox_to_anchor=(1.01, 1.0))
    context = (f"lecture 2R, {result['case']} case, {mode_text('sampled', result.get('rate_hz', RATE_HZ))}; "
               f"{result['runs_per_level']} seeded draws per level; {LINK2_ASSUMED}")
    _title(fig, 'Robustness to model error', 'max tip error per law', context)
    fig.tight_layout()
    return [_finish(fig, Path(out) / f'{_slug(name)}.png')]


def save_study(result: dict[str, Any], out: str | Path, plot: Any, name: str) -> dict[str, Any]:
    """A study's figures (`plot(result, out_dir)`) and `<name>.json` into `out`; their paths go
    into the result's 'plots' and 'json'."""
    import json
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    result['plots'] = [str(p) for p in plot(result, out_dir)]
    result['json'] = str(out_dir / f'{name}.json')
    Path(result['json']).write_text(json.dumps(result, indent=1))
    return result


def plot_identification(result: Mapping[str, Any], out: str | Path) -> list[Path]:
    """The identification study's figures: each robot's tip error with the prior, identified and
    exact model; the adaptive law's passes and its estimates over time."""
    robots = result['robots']
    err = result['prior_error']
    prior_text = f"controller prior: masses +{err['mass']:.0%}, CG offsets +{err['com']:.0%}"
    fig, axes = plt.subplots(len(robots), 1, figsize=(8, 2.6 * len(robots)), squeeze=False)
    for ax, (name, r) in zip(axes[:, 0], robots.items(), strict=True):
        t = np.asarray(r['t'])
        for model, style in (('prior', '-'), ('identified', '--'), ('exact', ':')):
            ax.plot(t, np.maximum(r['tip_error'][model], 1e-12), style, linewidth=1.2,
                    label=f"{model}: max {r['max_tip_error'][model]:.2e} m")
        ax.set_yscale('log')
        ax.set_ylabel('|x_d - x| (m)')
        ax.set_title(f"{name}, case {r['case']} ({r['samples']} excitation samples, condition "
                     f"{r['excitation_condition']:.3g})", fontsize=9)
        ax.grid(True, which='both', alpha=0.3)
        ax.legend(fontsize=LEGEND_SIZE, loc='lower right')
    axes[-1, 0].set_xlabel('t (s)')
    _title(fig, 'Identification', 'tip error with each model', f"{mode_text('sampled')}; {prior_text}")
    fig.tight_layout()
    paths = [_finish(fig, Path(out) / 'identification_tracking.png')]
    a = result.get('adaptive')
    if a:
        fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.5))
        passes = np.arange(1, a['passes'] + 1)
        for law, marker in (('computed_torque', 's'), ('adaptive_computed_torque', 'o')):
            left.plot(passes, a[law]['per_pass'], marker=marker, label=LAW_TITLES.get(law, law))
        left.set_yscale('log')
        left.set_xlabel('pass')
        left.set_ylabel('max tip error of the pass (m)')
        left.grid(True, which='both', alpha=0.3)
        left.legend(fontsize=LEGEND_SIZE)
        est = a['estimates']
        values, exact = np.asarray(est['values']), np.asarray(est['exact'])
        for i, label in enumerate(est['names']):
            right.plot(est['t'], values[:, i] / exact[i], linewidth=1.0, label=label)
        right.axhline(1.0, color='k', linewidth=0.6)
        right.set_xlabel('t (s)')
        right.set_ylabel('estimate / exact')
        right.grid(True, alpha=0.3)
        right.legend(fontsize=LEGEND_SIZE)
        _title(fig, 'Adaptive computed torque', f"case {a['case']}, pass by pass, and its estimates",
               f"{mode_text('sampled', a['rate_hz'])}; {prior_text}")
        fig.tight_layout()
        paths.append(_finish(fig, Path(out) / 'identification_adaptive.png'))
    return paths

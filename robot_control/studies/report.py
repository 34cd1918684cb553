"""`robot-control report BAG [BAG ...] --out DIR [--config CFG] [--log] [--json]`.

Tables and figures from recorded stack runs, so runs can be compared side by side. Per bag:
per-joint max and RMS joint error, tip error (needs the robot model: ``--config``), peak and
RMS torque, the controller's saturation count, and timing (state period jitter,
state-to-command latency, commands that beat the next state). Writes ``report.json`` and one
PNG per quantity (one line per run) into ``--out``. Every run is drawn on trajectory time, so
lockstep and realtime runs line up; saturated steps and feed holds are shaded.

Bad input (not a bag, corrupt MCAP, no tracking error topic) gives one line on stderr and
exit code 1, never a traceback; a hostile bag (a file outside the bag directory, a YAML bomb)
is refused with exit code 2. See docs/bags.md (robot-control report: legends, time axis,
shading).
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ['main', 'summarize', 'format_run', 'format_overview']

#: run/*.json and run/overrides.yaml of a bag are a few KiB; larger ones are refused.
RUN_FILE_MAX_BYTES = 1 << 20


class ReportError(Exception):
    """One-line message for the user; ``code`` is the exit code (2: a refused, hostile bag)."""

    def __init__(self, message: str, code: int = 1) -> None:
        super().__init__(message)
        self.code = code


def _model_and_rate(config: str | None) -> tuple[Any, float, str, dict[str, Any]]:
    """(true model or None, control rate, assumption note for figure titles, the trajectory
    publisher's parameters of the params file)."""
    from robot_control.params.schema import check_value, default, value
    if not config:
        return None, float(default('plant.rate_hz')), '', {}
    from robot_control.core.validation import ConfigError, ModelError
    from robot_control.params.config import build_model, load_params
    try:
        params = load_params(config, 'trajectory_publisher')
        model = build_model(params)
    except (ConfigError, ModelError) as exc:
        raise ReportError(f'--config {config}: {exc}') from None
    try:
        rate = value(params, 'plant.rate_hz')
        check_value('plant.rate_hz', rate)   # the schema's type and range
    except ConfigError as exc:
        raise ReportError(f'--config {config}: {exc}') from None
    return model, float(rate), _assumption(config), params


def _overrides(bag: Path) -> dict[str, Any]:
    """The runner's overlay in the bag (``run/overrides.yaml``), or {} when there is none
    or it is unusable; read as bag YAML (no aliases, bounded) and only from inside the bag.

    It names the run for the legends and gives the trajectory publisher's start hold; it is not
    read as a robot description: tip errors come only from ``--config``."""
    from robot_control.bag import BagError, UnsafeBagError
    from robot_control.bag.reader import load_bag_yaml, read_bag_file
    base = bag if bag.is_dir() else bag.parent
    path = base / 'run' / 'overrides.yaml'
    try:
        raw = read_bag_file(base, path, RUN_FILE_MAX_BYTES)
        if raw is None:
            return {}
        data = load_bag_yaml(raw, str(path))
    except UnsafeBagError as exc:
        raise ReportError(str(exc), code=2) from None
    except (OSError, BagError):
        return {}
    return data if isinstance(data, dict) else {}


def _section(overrides: dict[str, Any], key: str) -> dict[str, Any]:
    value = (overrides.get(key)
             or {}).get('ros__parameters') if isinstance(overrides.get(key), dict) else None
    return value if isinstance(value, dict) else {}


def run_info(bag: Path, params: dict[str, Any]) -> dict[str, Any]:
    """Law, model error, case, timing mode and start hold of a stack run: the bag's
    overrides over the params file's values (either may be missing)."""
    ov = _overrides(bag)
    common, plant = _section(ov, '/**'), _section(ov, '/**/sim_plant').get('plant') or {}
    traj = _section(ov, '/**/trajectory_publisher')
    ctl = {**(params.get('controller') or {}), **(common.get('controller') or {})}
    err = ctl.get('model_error') if isinstance(ctl.get('model_error'), dict) else {}
    # the hold the trajectory publisher used (its stats), else what it was given
    from robot_control.params.schema import value as schema_value
    delay = _stat(bag, 'trajectory_publisher', 'start_delay_s')
    if delay is None:
        delay = traj.get('start_delay', common.get('start_delay', schema_value(params, 'start_delay')))
    # the params file's law only for a runner's bag (its overlay names --law when given)
    return {'law': ctl.get('law') if ov else None, 'case': common.get('case') or None,
            'mode': plant.get('timing') or None,
            'model_error': {k: float(err[k]) for k in ('mass', 'com')
                            if isinstance(err.get(k), (int, float))},
            'start_delay': float(delay) if isinstance(delay, (int, float)) and not isinstance(delay, bool)
            else 0.0}


def run_label(info: dict[str, Any], fallback: str) -> str:
    """'computed torque (10 %/5 % model error), fast case, realtime' (the bag name if nothing is known)."""
    from robot_control.studies.plotting import LAW_TITLES
    if not info.get('law'):
        return fallback
    err = info.get('model_error') or {}
    text = LAW_TITLES.get(info['law'], info['law'])
    if any(err.values()):
        text += f" ({err.get('mass', 0.0):.0%}/{err.get('com', 0.0):.0%} model error)"
    parts = [text] + ([f"{info['case']} case"] if info.get('case')
                      else []) + ([info['mode']] if info.get('mode') else [])
    return ', '.join(parts)


def _assumption(config: str) -> str:
    """What the config's header says is assumed (lecture 2R: link 2; five-axis: the whole model)."""
    from robot_control.studies.plotting import LINK2_ASSUMED
    try:
        text = Path(config).read_text()
    except OSError:
        return ''
    if 'REPRESENTATIVE MODEL' in text:
        return 'representative model (assumed)'
    if 'Link 2 is NOT given' in text or Path(config).stem == 'lecture_2r':
        return LINK2_ASSUMED
    return ''


def _stat(bag: Path, node: str, key: str) -> float | None:
    """A number from a node's stats in the bag (``run/<node>.json``, written by the runner)."""
    from robot_control.bag import BagError, UnsafeBagError
    from robot_control.bag.reader import read_bag_file
    base = bag if bag.is_dir() else bag.parent
    stats = base / 'run' / f'{node}.json'
    try:
        raw = read_bag_file(base, stats, RUN_FILE_MAX_BYTES)
        if raw is None:
            return None
        value = json.loads(raw).get(key)
    except UnsafeBagError as exc:
        raise ReportError(str(exc), code=2) from None
    except (OSError, ValueError, AttributeError, BagError):
        return None
    return value if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def _saturations(bag: Path) -> int | None:
    """The controller's saturation count, from ``run/computed_torque_controller.json`` in the bag
    directory (written by ``robot-control run``); None without it."""
    value = _stat(bag, 'computed_torque_controller', 'saturations')
    return None if value is None else int(value)


class _Collect(logging.Handler):
    """Keeps the bag reader's warnings (damaged files) so an error stays one line."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage().splitlines()[0])


def _load(path: str, model: Any) -> Any:
    p = Path(path)
    if not p.exists():
        raise ReportError(f'{path}: no such file or directory')
    bag_log = logging.getLogger('robot_control.bag')
    collect = _Collect()
    bag_log.addHandler(collect)
    try:
        run = _read(p, model)
    except ReportError as exc:
        note = f' ({collect.messages[0]})' if collect.messages else ''
        raise ReportError(f'{exc}{note}', exc.code) from None
    finally:
        bag_log.removeHandler(collect)
    from robot_control.bag import one_line
    for m in collect.messages:
        print(f'robot-control report: warning: {one_line(m)}', file=sys.stderr)
    if run.unreadable_chunks:
        print(f'robot-control report: warning: {one_line(path)}: {_skipped(run)}; '
              'the report covers the rest', file=sys.stderr)
    return run


def _skipped(run: Any) -> str:
    n = f"{'at least ' if run.skipped_at_least else ''}{run.skipped_messages}"
    chunks = f"{run.unreadable_chunks} unreadable chunk{'s' if run.unreadable_chunks > 1 else ''}"
    return f'skipped {n} messages in {chunks} (corrupt bag)'


def _read(p: Path, model: Any) -> Any:
    from robot_control.bag import BagError, UnsafeBagError
    from robot_control.results.analysis import load_run
    path = str(p)
    try:
        return load_run(p, model, label=p.resolve().name if p.name in ('', '.', '..') else p.name)
    except UnsafeBagError as exc:
        raise ReportError(str(exc), 2) from None
    except (BagError, ValueError) as exc:
        raise ReportError(str(exc).splitlines()[0] if str(exc) else f'{path}: unreadable bag') from None
    except (KeyError, IndexError, TypeError, AssertionError, EOFError, OSError) as exc:
        msg = f'{path}: cannot read the run ({type(exc).__name__}: {exc})'
        raise ReportError(msg.splitlines()[0]) from None
    except Exception as exc:  # noqa: BLE001 - e.g. CDR decoding errors from rosbags: one line, not a traceback
        msg = f'{path}: cannot decode the run ({type(exc).__name__}: {exc})'
        raise ReportError(msg.splitlines()[0]) from None


def summarize(run: Any, bag: Path, rate_hz: float, info: dict[str, Any] | None = None) -> dict[str, Any]:
    """One run's tracking, saturation and timing figures, as report.json holds them.

    Timing uses the recorder's log times (wall clock). In lockstep runs the plant does not keep
    real time, so period jitter there measures the stack's speed, not a deadline."""
    from robot_control.results.analysis import intervals, saturated_rows, timing_summary, tracking_summary
    if len(run.t) == 0:
        raise ReportError(f'{bag}: no controller steps with a matching joint state')
    track = tracking_summary(run)
    sat = saturated_rows(run.tau, run.effort_limits)
    return {
        'label': run.label, 'bag': str(bag), 'joints': list(run.joints), 'run': info or {},
        'command_kind': run.command_kind,
        'time_axis': run.time_axis,
        'saturated_steps': int(sat.sum()) if run.effort_limits is not None else None,
        'saturated_intervals_s': intervals(run.t, sat, 1.0 / rate_hz),
        'safe_intervals_s': [list(iv) for iv in run.safe_intervals],
        'duration_s': float(run.t[-1] - run.t[0]) if len(run.t) else 0.0,
        'tracking': track, 'saturations': _saturations(bag),
        'timing': timing_summary(run, 1.0 / rate_hz), 'period_s': 1.0 / rate_hz,
        'message_counts': dict(run.counts),
        'skipped_messages': run.skipped_messages, 'unreadable_chunks': run.unreadable_chunks,
        'skipped_at_least': run.skipped_at_least,
        'excluded_states': dict(run.excluded_states),
        'controllers': controller_phases(run),
    }


def controller_phases(run: Any) -> list[dict[str, Any]]:
    """Who answered which rows, in order: [{controller, from_s, to_s, steps}] (one entry per
    phase; a single controller gives one)."""
    import numpy as np
    rc, names = getattr(run, 'row_controller', None), getattr(run, 'controllers', [])
    if rc is None or not len(rc) or not names:
        return []
    edges = [0, *(np.nonzero(np.diff(rc) != 0)[0] + 1).tolist(), len(rc)]
    return [{'controller': names[int(rc[a])], 'from_s': float(run.t[a]), 'to_s': float(run.t[b - 1]),
             'steps': b - a} for a, b in zip(edges[:-1], edges[1:], strict=True)]


def _ms(d: dict[str, Any] | None, key: str) -> str:
    return f'{d[key] * 1e3:.3f}' if d and key in d else 'n/a'


def format_run(s: dict[str, Any]) -> str:
    tr, tm = s['tracking'], s['timing']
    names = s['joints'] or [f'joint{j + 1}' for j in range(len(tr['peak_torque']))]
    head = ['joint', 'max |e| (rad)', 'rms e (rad)', 'peak |tau| (N m)', 'rms tau (N m)']
    if s.get('command_kind') == 'reference':   # a servo run: its commands are theta*
        head[3:] = ['peak |theta*| (rad)', 'rms theta* (rad)']
    f = '.4f' if s.get('command_kind') == 'reference' else '.1f'
    rows = [[n, f"{tr['max_joint_error_per_joint'][j]:.3e}", f"{tr['rms_joint_error_per_joint'][j]:.3e}",
             format(tr['peak_torque'][j], f), format(tr['rms_torque'][j], f)] for j, n in enumerate(names)]
    w = [max(len(r[i]) for r in rows + [head]) for i in range(len(head))]
    out = [f"run {s['label']}  ({s['bag']}): {tr['steps']} steps, {s['duration_s']:.3f} s"]
    phases = s.get('controllers') or []
    if len(phases) > 1:   # a switch: the figures draw each phase in a line style of its own
        out.append('  controllers: ' + ', then '.join(
            f"{p['controller']} {p['from_s']:.3f}-{p['to_s']:.3f} s ({p['steps']} steps)" for p in phases))
    out += ['  ' + '  '.join(c.ljust(w[i]) if i == 0 else c.rjust(w[i]) for i, c in enumerate(r))
            for r in [head] + rows]
    if 'max_tip_error' in tr:
        out.append(f"  tip error: max {tr['max_tip_error']:.3e} m   max |e_x| {tr['max_tip_error_x']:.3e} m "
                   "  "
                   f"max |e_y| {tr['max_tip_error_y']:.3e} m")
    else:
        out.append('  tip error: n/a (no --config robot model)')
    sat = s['saturations']
    at_limit = s.get('saturated_steps')
    safe = s.get('safe_intervals_s') or []
    out.append(f"  saturations: {sat if sat is not None else 'n/a'} (controller); commands at the effort "
               "limit: "
               f"{at_limit if at_limit is not None else 'n/a (no --config)'} steps in "
               f"{len(s.get('saturated_intervals_s') or [])} interval(s); safe action: "
               + (', '.join(f'{a:.3f}-{b:.3f} s' for a, b in safe) if safe else 'none'))
    if s.get('unreadable_chunks'):
        n = f"{'at least ' if s.get('skipped_at_least') else ''}{s['skipped_messages']}"
        out.append(f"  skipped: {n} messages in {s['unreadable_chunks']} unreadable chunks "
                   '(corrupt bag; everything above is from the readable rest)')
    if any((s.get('excluded_states') or {}).values()):   # states not the plant's (another publisher)
        from robot_control.results.analysis import excluded_text
        out.append(f"  excluded states: {excluded_text(s['excluded_states'])}")
    jit, lat = tm.get('period_jitter_s'), tm.get('state_to_command_latency_s')
    on = tm.get('on_time_fraction')
    out.append(f"  timing (period {s['period_s'] * 1e3:g} ms, wall-clock log times): "
               f"jitter p50 {_ms(jit, 'p50')} p99 {_ms(jit, 'p99')} ms; "
               f"state->command latency p50 {_ms(lat, 'p50')} p99 {_ms(lat, 'p99')} ms; "
               f"on time {f'{on * 100:.1f} %' if on is not None else 'n/a'}")
    return '\n'.join(out)


def format_overview(summaries: Sequence[dict[str, Any]]) -> str:
    """One row per run, side by side."""
    head = ['run', 'max |e_q| (rad)', 'max tip err (m)', 'peak |tau| (N m)', 'sat', 'lat p99 (ms)', 'on time']
    rows = []
    for s in summaries:
        tr, tm = s['tracking'], s['timing']
        on = tm.get('on_time_fraction')
        servo = s.get('command_kind') == 'reference'
        rows.append([s['label'], f"{tr['max_joint_error']:.3e}",
                     f"{tr['max_tip_error']:.3e}" if 'max_tip_error' in tr else 'n/a',
                     ' '.join(f'{v:.3f}' if servo else f'{v:.1f}' for v in tr['peak_torque'])
                     + (' rad (theta*)' if servo else ''),
                     str(s['saturations']) if s['saturations'] is not None else 'n/a',
                     _ms(tm.get('state_to_command_latency_s'), 'p99'),
                     f'{on * 100:.1f} %' if on is not None else 'n/a'])
    w = [max(len(r[i]) for r in rows + [head]) for i in range(len(head))]
    return '\n'.join('  '.join(c.ljust(w[i]) if i == 0 else c.rjust(w[i]) for i, c in enumerate(r)).rstrip()
                     for r in [head, ['-' * x for x in w]] + rows)


def _unique_labels(runs: Sequence[Any]) -> None:
    seen: dict[str, int] = {}
    for r in runs:
        n = seen.get(r.label, 0)
        seen[r.label] = n + 1
        if n:
            r.label = f'{r.label} ({n + 1})'


def main(args: argparse.Namespace) -> int:
    try:
        return _main(args)
    except ReportError as exc:
        from robot_control.bag import one_line
        print(f'robot-control report: {one_line(exc)}', file=sys.stderr)
        return exc.code


def _main(args: argparse.Namespace) -> int:
    bags = list(getattr(args, 'bags', []) or [])
    if not bags:
        raise ReportError('no bags given')
    from robot_control.bag import BagError
    from robot_control.bag.reader import require_utf8_path
    try:
        for b in bags:
            require_utf8_path(b)
        require_utf8_path(getattr(args, 'out', None) or 'out/report', '--out path')
    except BagError as exc:
        raise ReportError(str(exc)) from None
    out = Path(getattr(args, 'out', None) or 'out/report')
    model, rate, assumption, params = _model_and_rate(getattr(args, 'config', None))
    from robot_control.results.analysis import align_on_trajectory_time
    runs = [_load(b, model) for b in bags]
    infos = [run_info(Path(b), params) for b in bags]
    for r, info in zip(runs, infos, strict=True):
        r.label = run_label(info, r.label)
        r.effort_limits = None if model is None else model.effort_limits
        align_on_trajectory_time(r, info['start_delay'], 1.0 / rate)
    _unique_labels(runs)
    summaries = [summarize(r, Path(b), rate, info) for r, b, info in zip(runs, bags, infos, strict=True)]
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ReportError(f'--out {out}: cannot create ({exc.strerror or exc})') from None
    from robot_control.studies.plotting import context_text, plot_runs, plot_tip_paths
    try:
        kw: dict[str, Any] = {'title': '\n'.join(r.label for r in runs),   # one line per run
                              'context': context_text('stack', assumption or None, rate)}
        pngs = plot_runs(runs, out, log=bool(getattr(args, 'log', False)), **kw)
        pngs += plot_tip_paths(runs, out, **kw)
    except OSError as exc:
        raise ReportError(f'--out {out}: cannot write plots ({exc.strerror or exc})') from None
    report = {'runs': summaries, 'plots': [str(p) for p in pngs], 'config': getattr(args, 'config', None),
              'assumption': assumption, 'rate_hz': rate}
    report_path = out / 'report.json'
    try:
        report_path.write_text(json.dumps(report, indent=1))
    except OSError as exc:
        raise ReportError(f'--out {out}: cannot write report.json ({exc.strerror or exc})') from None
    if getattr(args, 'json', False):
        print(json.dumps(report, indent=1))
        return 0
    if assumption:
        print(f'model: {getattr(args, "config", "")} ({assumption}); runs recorded on the ROS 2 stack, '
              f'sampled {rate:g} Hz ZOH')
    for s in summaries:
        print(format_run(s))
        print()
    if len(summaries) > 1:
        print(format_overview(summaries))
        print()
    print(f'wrote {report_path}')
    for p in pngs:
        print(f'wrote {p}')
    return 0

"""The lecture's five-axis servo experiment (slides 19-24) through the full stack.

Plain theta_d, PD-equivalent and model-based reference shaping (the servo_* laws), each one a
lockstep run of the four nodes with the plant in servo mode (the servo as hardware), and
each compared with the offline servo plant step for step. The table puts max |e| per joint
(deg) next to what the lecture reports for its experiment (PD-equivalent -> model-based:
joint 1 5 -> 2 deg, joint 2 about 2.5 -> 1.5, joint 3 about 1.25 -> 0.75 on one side,
joints 4 and 5 "almost no difference"). The lecture's "PD" is our PD-equivalent shaping; it
shows no plain-reference run.

REPRESENTATIVE, not the lecture's robot: the arm's masses and lengths and every motor, gear
and servo value are assumed (config/five_axis.yaml), and the lecture's numbers come from an
experiment read off its plots.
"""
from __future__ import annotations

import copy
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from robot_control.core.laws import SERVO_LAWS

__all__ = ['run_servo_study', 'format_servo_table', 'LAW_TEXT', 'REPORTED_DEG', 'ASSUMPTION']

ASSUMPTION = ('five-axis arm REPRESENTATIVE (masses, lengths assumed); '
              'motor, gear, lash and servo gains ASSUMED (config/five_axis.yaml servo section); '
              'lecture values from its experiment plots, approximate')

#: How the table and the plot legends name each law.
LAW_TEXT = {'servo_plain': 'servo_plain (theta_d)',
            'servo_pd_equivalent': 'servo_pd_equivalent (+ thetadd_d/Kp + Kv/Kp thetad_d)',
            'servo_model_based': 'servo_model_based (+ V_mdl/Kp)'}

#: The lecture's max errors per joint (deg), PD-equivalent and model-based, from its experiment
#: ( joints 2-3 from its text, joints 4-5 stated only as
#: "almost no difference": None).
REPORTED_DEG: dict[str, list[float | None]] = {
    'servo_pd_equivalent': [5.0, 2.5, 1.25, None, None],
    'servo_model_based': [2.0, 1.5, 0.75, None, None],
}


def _reported() -> tuple[dict[str, list[float | None]], str]:
    return copy.deepcopy(REPORTED_DEG), 'the lecture (docs/servo.md)'


def _config(config: str | Path | None) -> Path:
    if config is not None:
        return Path(config)
    local = Path('config') / 'five_axis.yaml'
    return local if local.is_file() else Path(__file__).resolve().parents[2] / 'config' / 'five_axis.yaml'


def run_servo_study(out: str | Path | None = None, config: str | Path | None = None, case: str = 'experiment',
                    laws: Sequence[str] = SERVO_LAWS, bags: str | Path | None = None) -> dict[str, Any]:
    """Each law through the stack (runner, lockstep); the plot goes to `out`, the bags to `bags`
    (default: a temporary folder, removed)."""
    from robot_control.launch.runner import RunOptions, run
    from robot_control.params.config import build_model, load_params
    from robot_control.results.analysis import load_run
    bad = [law for law in laws if law not in SERVO_LAWS]
    if bad or not laws:
        raise ValueError(f'study five_axis_servo: laws must be some of {", ".join(SERVO_LAWS)}, got '
                         f'{list(laws)}')
    cfg = _config(config)
    model = build_model(load_params(cfg))
    reported, source = _reported()
    keep = bags is not None
    bag_root = Path(bags) if keep else Path(tempfile.mkdtemp(prefix='robot_control_servo_study_'))
    result: dict[str,
                 Any] = {'study': 'five_axis_servo', 'config': str(cfg), 'case': case, 'mode': 'lockstep',
                              'assumption': ASSUMPTION, 'reported_source': source,
                              'joints': list(model.joint_names),
                              'laws': {}, 'plots': []}
    runs = []
    try:
        bag_root.mkdir(parents=True, exist_ok=True)
        for law in laws:
            bag = bag_root / law
            s = run(RunOptions(config=cfg, law=law, case=case, mode='lockstep', bag=bag))
            data = load_run(bag, model, label=LAW_TEXT[law])
            runs.append(data)
            diff = s.get('offline_max_abs_diff', {})
            result['laws'][law] = {
                'max_error_deg': np.degrees(np.max(np.abs(data.q_d - data.q), axis=0)).tolist(),
                'offline_max_error_deg': np.degrees(np.asarray(
                    s['offline_tracking']['max_joint_error_per_joint'])).tolist() if 'offline_tracking' in s
                                   else None,
                'offline_max_abs_diff_q': diff.get('q'), 'offline_max_abs_diff_reference': diff.get('tau'),
                'steps': diff.get('steps_compared'), 'health': s['health']['verdict'],
                'servo_saturated_steps': s['health'].get('saturated_steps', 0),
                'reported_deg': reported.get(law), 'bag': str(bag) if keep else None}
        if out is not None:
            from robot_control.studies.plotting import plot_error_comparison
            colors = {'servo_plain': 'tab:gray', 'servo_pd_equivalent': 'tab:red',
                      'servo_model_based': 'tab:blue'}
            paths = plot_error_comparison(
                runs, out, log=False, name='five_axis_servo_errors',
                title=f'Five-axis servo, reference shaping (case {case}, stack in lockstep)',
                context='REPRESENTATIVE arm; motor, gear, lash and servo gains ASSUMED',
                styles=[{'color': colors[law]} for law in laws], degrees=True)   # as the table
            result['plots'] = [str(p) for p in paths]
    finally:
        if not keep:
            shutil.rmtree(bag_root, ignore_errors=True)
    return result


def _deg(v: float | None) -> str:
    return '-' if v is None else f'{v:.2f}'


def format_servo_table(result: Mapping[str, Any]) -> str:
    """max |e| per joint (deg): ours per law, the lecture's where it reports one."""
    laws = list(result['laws'])
    joints = result['joints']
    head = ['joint'] + [f'{law.removeprefix("servo_")}' for law in laws] + ['lecture pd_eq', 'lecture model']
    rows = []
    for j, name in enumerate(joints):
        rep = [REPORTED_DEG['servo_pd_equivalent'][j], REPORTED_DEG['servo_model_based'][j]]
        for law, i in (('servo_pd_equivalent', 0), ('servo_model_based', 1)):
            if law in result['laws'] and result['laws'][law].get('reported_deg'):
                rep[i] = result['laws'][law]['reported_deg'][j]
        lecture = [_deg(r) if r is not None else 'no diff.' for r in rep]
        rows.append([name] + [_deg(result['laws'][law]['max_error_deg'][j]) for law in laws] + lecture)
    widths = [max(len(r[i]) for r in rows + [head]) for i in range(len(head))]

    def line(cells: Sequence[str]) -> str:
        return '  '.join(c.ljust(w) if i == 0 else c.rjust(w) for i,
                         (c, w) in enumerate(zip(cells, widths, strict=True)))

    out = [f"Five-axis servo study (config {result['config']}, case {result['case']}, stack in lockstep)",
           result['assumption'], f"lecture values: {result['reported_source']}",
           'max |e| per joint (deg):', line(head), line(['-' * w for w in widths])] + [line(r) for r in rows]
    out.append('')
    for law, r in result['laws'].items():
        out.append(f"{LAW_TEXT[law]}: stack vs offline max |dq| {r['offline_max_abs_diff_q']:.3g} rad over "
                   f"{r['steps']} steps; servo voltage-limited steps {r['servo_saturated_steps']}; "
                   f"{r['health']}")
    if result.get('plots'):
        out.append('plots: ' + ', '.join(result['plots']))
    return '\n'.join(out)

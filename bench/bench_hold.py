"""Stability margin of a held command (not a test): how many periods may the plant apply
the last command before its safe action?

Offline, on the lecture's 2R fast case (computed torque, 10 % mass / 5 % CG error), the
sampled loop of the stack is run with the command of every state held for N extra periods
once, at each of a set of instants along the trajectory (one lost-and-held burst), and with
every command one period late throughout (a persistent delay). It prints the peak torque
and max tip error against the undisturbed run measured in the same run.

    .venv/bin/python bench/bench_hold.py [--json]
"""
from __future__ import annotations

import argparse
import json

import numpy as np

from robot_control.core.plant import Plant
from robot_control.core.simulate import period_ns, step_time
from robot_control.params.config import build_law, build_model, build_trajectory, estimate_model, load_params


def run(hold_at: int | None, hold_for: int, delay: int = 0, steps: int = 400) -> tuple[float, float]:
    """(peak |tau|, max tip error) with the command held `hold_for` periods from step hold_at."""
    params = load_params('config/lecture_2r.yaml')
    params['controller']['model_error'] = {'mass': 0.10, 'com': 0.05, 'sign': 1.0}
    model = build_model(params)
    law = build_law(params, estimate_model(params, model), 'computed_torque')
    traj = build_trajectory(params, model, 'fast')
    per = period_ns(200.0)
    start = traj.sample(0.0)
    plant = Plant(model, start.q, start.qd, substeps=10, effort_limits=model.effort_limits)
    history: list[np.ndarray] = []
    peak, tip = 0.0, 0.0
    applied = None
    for k in range(steps + 1):
        t = step_time(k, per)
        sp = traj.sample(t)
        tau = law.update(t, plant.q, plant.qd, sp)
        history.append(tau)
        tip = max(tip, float(np.linalg.norm(model.tip_position(plant.q) - model.tip_position(sp.q))))
        if hold_at is not None and hold_at < k <= hold_at + hold_for:
            pass  # keep `applied`: the command of state hold_at, held
        else:
            applied = history[max(k - delay, 0)]
        peak = max(peak, float(np.max(np.abs(applied))))
        if k < steps:
            plant.step(applied, per / 1e9)
    return peak, tip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--json', action='store_true')
    a = ap.parse_args()
    base_peak, base_tip = run(None, 0)
    rows = {'undisturbed': {'peak_tau': base_peak, 'max_tip_error': base_tip}}
    for n in (1, 2, 3, 4, 6, 10):
        worst = max((run(at, n) for at in range(10, 400, 15)), key=lambda r: r[0])
        rows[f'held {n}'] = {'peak_tau': worst[0], 'max_tip_error': worst[1]}
    rows['every command 1 period late'] = dict(zip(('peak_tau', 'max_tip_error'), run(None, 0, delay=1),
                                                   strict=True))
    for row in rows.values():
        row['peak_ratio'] = row['peak_tau'] / base_peak
        row['tip_ratio'] = row['max_tip_error'] / base_tip
    if a.json:
        print(json.dumps(rows, indent=1))
        return
    print(f"{'case':<30} {'peak |tau| N m':>15} {'x base':>8} {'max tip err m':>14} {'x base':>8}")
    for name, r in rows.items():
        print(f"{name:<30} {r['peak_tau']:>15.1f} {r['peak_ratio']:>8.2f} {r['max_tip_error']:>14.3e} "
              f"{r['tip_ratio']:>8.2f}")


if __name__ == '__main__':
    main()

"""Robustness-study benchmark (not a test): 1000 simulated runs, batched against serial.

Batched: `robot-control study robustness`'s own path, every run of a law at once,
vectorised across runs (numpy, closed-form 2R dynamics, one process). Serial: the same
perturbations one run at a time through Pinocchio and `simulate` (the one-run simulator),
timed on a subset of the same runs in the same process and extrapolated per run. Both
on the lecture's 2R fast case (2 s, 200 Hz, RK4 x 10). Target: 1000 runs under 60 s.

    .venv/bin/python bench/bench_robustness.py [--runs 40] [--serial-runs 2] [--json]
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from robot_control.studies.robustness import (
    LAWS,
    draw_errors,
    estimates,
    run_batched,
    run_robustness,
    run_serial,
    setup,
)

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'lecture_2r.yaml'
LEVELS = (0.0, 0.075, 0.15, 0.225, 0.30)   # 5 levels x 40 runs x 5 laws = 1000 runs


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--runs', type=int, default=40, help='draws per level (5 levels, 5 laws)')
    ap.add_argument('--serial-runs', type=int, default=2, help='draws per level run serially (the baseline)')
    ap.add_argument('--json', action='store_true')
    a = ap.parse_args()
    batched = run_robustness(CONFIG, levels=LEVELS, runs=a.runs, seed=0)
    s = setup(CONFIG, 'fast')
    serial_s, n_serial, worst_dq = 0.0, 0, 0.0
    for u in LEVELS:
        # the batch's first draws
        models = estimates(s.description, *draw_errors(u, a.serial_runs, 2, seed=0))
        for law in LAWS:
            ref = run_batched(s, law, models)   # not timed: only to check that both give the same runs
            for i, m in enumerate(models):
                t0 = time.perf_counter()
                one = run_serial(s, law, m)
                serial_s += time.perf_counter() - t0
                n_serial += 1
                if not one.saturations:   # saturated runs are unstable loops: rounding grows (robustness.py)
                    worst_dq = max(worst_dq, float(np.max(np.abs(one.q - ref.q[i]))))
    per_serial = serial_s / n_serial
    per_batched = batched['wall_s'] / batched['runs']
    res = {
        'runs': batched['runs'], 'levels': list(LEVELS), 'runs_per_level': a.runs,
        'batched_wall_s': batched['wall_s'], 'batched_ms_per_run': 1e3 * per_batched,
        'serial_runs_timed': n_serial, 'serial_ms_per_run': 1e3 * per_serial,
        'serial_wall_s_for_all_runs': per_serial * batched['runs'],
        'speedup_batched_over_serial': per_serial / per_batched,
        'max_abs_dq_batched_vs_serial_unsaturated': worst_dq,
        'target_1000_runs_under_60s': batched['wall_s'] * 1000 / batched['runs'] < 60.0,
    }
    if a.json:
        print(json.dumps(res, indent=1))
        return 0
    print(f"batched (vectorised across runs, 1 process): {res['runs']} runs in {res['batched_wall_s']:.1f} s "
          f"({res['batched_ms_per_run']:.2f} ms/run)")
    print(f"serial (Pinocchio, one run at a time), same run: {n_serial} runs timed, "
          f"{res['serial_ms_per_run']:.1f} ms/run -> {res['serial_wall_s_for_all_runs']:.0f} s for "
          f"{res['runs']} runs")
    print(f"batched / serial: x{res['speedup_batched_over_serial']:.1f} faster; max |dq| between them on "
          f"unsaturated runs {worst_dq:.1e} rad")
    print(f"target 1000 runs under 60 s: {'PASS' if res['target_1000_runs_under_60s'] else 'FAIL'}")
    return 0


if __name__ == '__main__':
    raise SystemExit(main())

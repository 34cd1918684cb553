"""Core benchmark (not a test): control-law update time and offline simulation speed.

The controller's per-step compute in the core is the law's `update()` (checks, the law,
saturation); it is timed for every law with each params file's own model and gains: the
lecture 2R, the five-axis arm and the Panda (URDF). Each figure is printed with
Pinocchio's bare RNEA call on the same model, measured in the same run, as the baseline.
Every update of an offline run is timed in place too (computed torque and the adaptive law).
Targets: computed torque update on the Panda under 50 us (1 % of the 5 ms period); the
adaptive update on the Panda, in a run, under 100 us; the lecture's 2 s fast case, sampled,
in under 0.5 s wall.

    .venv/bin/python bench/bench_core.py [--json]
"""
from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable

import numpy as np
import pinocchio as pin

from robot_control.core.laws import LAWS
from robot_control.core.simulate import simulate
from robot_control.core.trajectory import Setpoint
from robot_control.core.validation import ConfigError
from robot_control.params.config import build_law, build_model, build_trajectory, load_params


def per_call_us(fn: Callable[[], object], repeat: int = 2000) -> float:
    """Best of 5 batches, in microseconds per call."""
    fn()
    best = np.inf
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(repeat):
            fn()
        best = min(best, (time.perf_counter() - t0) / repeat)
    return best * 1e6


#: The arms whose controller update is measured: params file, and which laws apply.
CONFIGS = {'2r': 'config/lecture_2r.yaml', 'five_axis': 'config/five_axis.yaml', 'panda': 'config/panda.yaml'}


def bench_laws(config: str) -> dict[str, dict[str, float]]:
    """Each law's update() with the params file's own gains and model, against a bare
    pin.rnea on the same model in the same run (ratio = law / rnea)."""
    params = load_params(config)
    model = build_model(params)
    rng = np.random.default_rng(0)
    n = model.dof
    q, qd = rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)
    sp = Setpoint(0.0, q + 0.01, qd, rng.uniform(-1, 1, n))
    pm, pd = model._model, model._model.createData()  # bare Pinocchio, no wrapper
    zero = np.zeros(n)
    rnea = lambda: pin.rnea(pm, pd, q, qd, zero)  # noqa: E731
    out = {'rnea_baseline': {'us': per_call_us(rnea), 'ratio': 1.0}}
    for law_name in LAWS:
        if law_name == 'cartesian_computed_torque' and not model.has_tip:
            continue
        try:
            law = build_law(params, model, law_name)
        except ConfigError:   # a law this arm's params file has no section for (the servo laws)
            continue
        # the baseline is re-measured next to each law: on a shared machine the load changes
        # between laws, and a ratio of two figures taken seconds apart would carry that change
        # time advances a period a call: a law with state (the adaptive estimate) does its update
        clock = iter(np.arange(1, 10**7) * 0.005)
        base, us = paired_us(rnea, lambda: law.update(next(clock), q, qd, sp))  # noqa: B023 (called here)
        out[law_name] = {'us': us, 'ratio': us / base, 'rnea_us': base}
    return out


#: The runs whose every law update is timed in place: params file, case.
RUNS = {'2r': ('config/lecture_2r.yaml', 'fast'), 'panda': ('config/panda.yaml', 'via_fast')}


def bench_in_run(config: str, case: str) -> dict[str, dict[str, float]]:
    """Computed torque and adaptive computed torque from the +10 %/+5 % prior, every update()
    of an offline run timed where it happens (the estimate moves, and is projected when a body
    nears its floor), against pin.rnea on the same model in the same run."""
    params = load_params(config)
    model = build_model(params)
    traj = build_trajectory(params, model, case)
    n = model.dof
    pm, pd = model._model, model._model.createData()
    q = np.zeros(n)
    out: dict[str, dict[str, float]] = {}
    for law_name in ('computed_torque', 'adaptive_computed_torque'):
        law = build_law(params, model.perturbed(0.10, 0.05), law_name)
        times: list[float] = []
        update = law.update

        def timed(*args: object, update: Callable[..., object] = update,
                  times: list[float] = times) -> object:
            t0 = time.perf_counter()
            result = update(*args)
            times.append(time.perf_counter() - t0)
            return result
        law.update = timed  # type: ignore[method-assign]
        simulate(model, law, traj, mode='sampled')
        base = per_call_us(lambda: pin.rnea(pm, pd, q, q, q))
        us = float(np.median(times)) * 1e6
        out[law_name] = {'us': us, 'p99_us': float(np.percentile(times, 99)) * 1e6, 'ratio': us / base,
                         'rnea_us': base, 'updates': len(times)}
    return out


def paired_us(base: Callable[[], object], fn: Callable[[], object], repeat: int = 1000,
              rounds: int = 7) -> tuple[float, float]:
    """Best per-call us of `base` and of `fn`, measured in alternating batches."""
    best = [np.inf, np.inf]
    for _ in range(rounds):
        for i, f in enumerate((base, fn)):
            f()
            t0 = time.perf_counter()
            for _ in range(repeat):
                f()
            best[i] = min(best[i], (time.perf_counter() - t0) / repeat)
    return best[0] * 1e6, best[1] * 1e6


def bench_sim() -> dict[str, float]:
    params = load_params('config/lecture_2r.yaml')
    model = build_model(params)
    traj = build_trajectory(params, model, 'fast')
    law = build_law(params, model.perturbed(0.10, 0.05), 'computed_torque')
    pm, pd = model._model, model._model.createData()
    q = np.zeros(2)
    base = per_call_us(lambda: pin.rnea(pm, pd, q, q, q))
    walls = []
    for _ in range(3):
        t0 = time.perf_counter()
        simulate(model, law, traj, mode='sampled')
        walls.append(time.perf_counter() - t0)
    wall = min(walls)
    # baseline: the bare RNEA time of the same number of dynamics evaluations (400 steps x 41)
    base_wall = base * 1e-6 * 400 * 41
    return {'wall_s': wall, 'sim_s_per_wall_s': traj.duration / wall, 'rnea_equivalent_s': base_wall,
            'ratio_to_rnea_equivalent': wall / base_wall}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--json', action='store_true')
    a = ap.parse_args()
    res: dict[str, dict] = {f'laws_{name}': bench_laws(path) for name, path in CONFIGS.items()}
    res['sim_lecture_fast_sampled'] = bench_sim()
    for name, (path, case) in RUNS.items():
        res[f'in_run_{name}'] = bench_in_run(path, case)
    ct = res['laws_panda']['computed_torque']['us']
    adaptive = res['in_run_panda']['adaptive_computed_torque']['us']
    sim = res['sim_lecture_fast_sampled']['wall_s']
    res['targets'] = {'panda_computed_torque_under_50us': ct < 50.0,
                      'lecture_fast_sampled_under_0.5s': sim < 0.5,
                      'panda_adaptive_in_run_under_100us': adaptive < 100.0}
    if a.json:
        print(json.dumps(res, indent=1))
        return 0
    for key in (f'laws_{name}' for name in CONFIGS):
        print(f'{key} ({CONFIGS[key[5:]]}): update() per call (ratio to bare pin.rnea in the same run)')
        for law, v in res[key].items():
            print(f'  {law:28s} {v["us"]:8.2f} us   x{v["ratio"]:.1f}')
    for name, (path, case) in RUNS.items():
        print(f'in a run ({path}, case {case}, prior +10 %/+5 %): update() median and p99 per call')
        for law, v in res[f'in_run_{name}'].items():
            print(f'  {law:28s} {v["us"]:8.2f} us  p99 {v["p99_us"]:8.2f} us   x{v["ratio"]:.1f} of rnea '
                  f'({v["updates"]} updates)')
    s = res['sim_lecture_fast_sampled']
    print(f'lecture 2R fast case, sampled, computed torque: {s["wall_s"]:.3f} s wall, '
          f'{s["sim_s_per_wall_s"]:.1f} sim s / wall s, x{s["ratio_to_rnea_equivalent"]:.1f} of the '
          'bare-RNEA time for the same number of dynamics calls')
    for k, ok in res['targets'].items():
        print(f'target {k}: {"PASS" if ok else "FAIL"}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())

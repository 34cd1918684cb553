"""Stack benchmark (not a test): lockstep throughput and realtime timing, over real DDS.

- lockstep: steps per second of the full stack (recorder running) on the lecture's 2R, at
  200 Hz and at 1 kHz, against its floor measured in the same run: one round trip of a bare
  rclpy ping-pong between two processes (the mean of one just before and one just after the
  lockstep runs), plus the plant's `Plant.step` and the law's `update()` along the same case
  in this process (target: a step within 1.25x the floor). Each also at the realtime loop's
  SCHED_FIFO 50 (`--realtime-priority 50`), against a ping-pong at that priority.
- realtime rows over --seconds (default 60) each, computed torque with a 10 % / 5 % model
  error: idle; two CPU hogs beside it without real-time priority; the same with priority
  (SCHED_FIFO 50, the runner's default); and 1 kHz with priority. Each row: max tip error
  and its ratio to the lockstep run of the same case measured in the same run, peak torque,
  commands on time at the plant (target 99.9 %), state-to-command latency p50/p99 and tick
  lateness (jitter) p50/p99/max, both on the plant's own clock, safe steps, missed ticks,
  and the CPU time the hypervisor stole from this VM during the row (/proc/stat steal).

With `--config config/panda.yaml` (or ur5.yaml) the same rows run on that arm: its
ready -> via -> ready moves repeated for the realtime rows, `via_fast` for the throughput.

    .venv/bin/python bench/bench_stack.py [--seconds 60] [--rows idle,hogs,hogs_rt,1khz,1khz_hogs_rt]
        [--startup N] [--config F] [--json]

It also prints each node's CPU time a lockstep step (against the round trip) and, with
--startup N (default 3), bench_startup's start-up rows (against `python -c "import rclpy"`).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.pingpong import measure_pingpong  # noqa: E402
from robot_control.launch.runner import RunOptions, run  # noqa: E402
from robot_control.params.schema import value  # noqa: E402
from robot_control.ros import env as ros_env  # noqa: E402

CONFIG = Path(__file__).resolve().parent.parent / 'config' / 'lecture_2r.yaml'


def _realtime_params(seconds: float, work: Path, config: Path = CONFIG) -> Path:
    """`config` with a case `bench` as long as the benchmark: its trajectory's moves, repeated
    (the lecture's up-and-down moves; an arm's ready -> via -> ready, 2 s a segment)."""
    import yaml
    data = yaml.safe_load(config.read_text())
    params = data['/**']['ros__parameters']
    p = params['trajectory']
    if config == CONFIG:
        moves = max(1, int(round(seconds / 2.0)))
        pts = [0.0, 0.55] + [0.0, 1.45, 0.0, 0.55] * moves
        p['points'], p['cases'] = pts, {'bench': 2.0 * moves}
    else:  # a joint-space via-point trajectory: repeat everything after its start point
        n = len(params['robot']['joints'])
        start, rest = p['points'][:n], p['points'][n:]
        segments = len(rest) // n
        moves = max(1, int(round(seconds / (2.0 * segments))))
        p['kind'], p['points'], p['cases'] = 'joint', start + rest * moves, {'bench': 2.0 * segments * moves}
    out = work / 'bench.yaml'
    out.write_text(yaml.safe_dump(data))
    return out


HOG = 'while True: pass'


def compute_floor_us(config: Path, case: str, rate_hz: float) -> dict[str, float]:
    """The plant's step and the law's update along `case` at `rate_hz`, as the nodes run them
    (computed torque, +10 %/+5 % model error): median microseconds per call."""
    from robot_control.core.plant import Plant
    from robot_control.params.config import build_law, build_model, build_trajectory, load_params
    params = load_params(config)
    model = build_model(params)
    traj = build_trajectory(params, model, case)
    law = build_law(params, model.perturbed(0.10, 0.05), 'computed_torque')
    start = traj.sample(0.0)
    plant = Plant(model, start.q, start.qd, substeps=int(value(params, 'plant.substeps')))
    dt = 1.0 / rate_hz
    steps, updates = [], []
    for k in range(int(traj.duration * rate_hz)):
        setpoint = traj.sample(k * dt)   # the trajectory publisher's work, not on the loop
        t0 = time.perf_counter()
        tau = law.update(k * dt, plant.q, plant.qd, setpoint)
        t1 = time.perf_counter()
        plant.step(tau, dt)
        steps.append(time.perf_counter() - t1)
        updates.append(t1 - t0)
    return {'plant_step_us': float(np.median(steps)) * 1e6, 'law_update_us': float(np.median(updates)) * 1e6}


def _hogs(n: int) -> list[subprocess.Popen[bytes]]:
    """n CPU-bound processes at normal priority: 'a busy process beside it'."""
    return [subprocess.Popen([sys.executable, '-c', HOG]) for _ in range(n)]


def steal_ms() -> float:
    """CPU time the hypervisor took from this VM's vCPUs so far (steal, /proc/stat), in ms of
    all CPUs together: a process at SCHED_FIFO is late by whatever the host steals."""
    fields = Path('/proc/stat').read_text().split('\n', 1)[0].split()
    hz = os.sysconf('SC_CLK_TCK')
    return int(fields[8]) * 1e3 / hz if len(fields) > 8 else 0.0


def _row(summary: dict, lock_tip: float) -> dict:
    p = summary['node_stats'].get('sim_plant', {})
    tr, h = summary['tracking'], summary['health']
    lat, tick = p.get('command_latency_us', {}), p.get('tick_lateness_us', {})
    return {'max_tip_error': tr['max_tip_error'], 'tip_ratio_to_lockstep': tr['max_tip_error'] / lock_tip,
            'peak_torque': tr['peak_torque'], 'on_time': p.get('on_time_fraction'),
            'latency_ms': {k: lat.get(k, 0.0) / 1e3 for k in ('p50', 'p99', 'max')},
            'tick_lateness_ms': {k: tick.get(k, 0.0) / 1e3 for k in ('p50', 'p99', 'max')},
            'safe_steps': h['safe_steps'], 'missed_ticks': h['missed_ticks'],
            'late_commands': h['late_commands'],
            'saturations': h['controller_saturations'], 'steps': tr['steps'], 'verdict': h['verdict']}


LOCKSTEP_RATES = (200.0, 1000.0)
#: lockstep at normal scheduling (the runner's default) and at the realtime loop's SCHED_FIFO 50
#: (`--realtime-priority 50`): the plant and controller hand each step to each other, and under
#: normal scheduling a hand-off waits behind the other two nodes' wake-ups
LOCKSTEP_PRIORITIES = (0, 50)

ROWS = {  # name -> (hogs, realtime priority, rate Hz)
    'idle': (0, 50, 200.0),
    'hogs': (2, 0, 200.0),
    'hogs_rt': (2, 50, 200.0),
    '1khz': (0, 50, 1000.0),
    '1khz_hogs_rt': (2, 50, 1000.0),
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--seconds', type=float, default=60.0)
    ap.add_argument('--rows', default=','.join(ROWS), help=f'comma-separated subset of {list(ROWS)}')
    ap.add_argument('--config', type=Path, default=CONFIG,
                    help='params file (default: the lecture 2R; e.g. config/panda.yaml: its via-point moves)')
    ap.add_argument('--startup', type=int, default=3, metavar='N',
                    help='repeats of the start-up rows (main job, Stack to first state; 0: none)')
    ap.add_argument('--json', action='store_true')
    a = ap.parse_args()
    config = a.config.resolve()
    rows = [r for r in a.rows.split(',') if r]
    unknown = [r for r in rows if r not in ROWS]
    if unknown:
        ap.error(f'unknown rows {unknown}')
    work = Path(tempfile.mkdtemp(prefix='rc_bench_'))

    def pingpong(priority: int) -> float:
        domain = ros_env.allocate_domain_id()
        try:
            return float(measure_pingpong(5.0, ros_env.ros_environment(domain), priority=priority)['rate_hz'])
        finally:
            ros_env.release_domain_id(domain)

    # the throughput cases: the lecture's fast case (2001 steps at 1 kHz) and, at 200 Hz, the same
    # moves ten times (4001 steps: the fast case's 401 are mostly the first steps' transient); an
    # arm's via_fast at both rates
    cases = {hz: ('fast_x10' if hz == 200.0 else 'fast') if config == CONFIG else 'via_fast'
             for hz in LOCKSTEP_RATES}
    # the baseline either side of the lockstep runs: this VM's ping-pong rate drifts (860 to
    # 2223 round trips/s seen in one evening), so one measurement can be far off the other.
    # Each priority against a ping-pong at that priority (0: normal scheduling).
    pings: dict[int, list[float]] = {}
    all_locks: dict[tuple[float, int], dict] = {}
    for prio in LOCKSTEP_PRIORITIES:
        before = pingpong(prio)
        for hz in LOCKSTEP_RATES:
            all_locks[hz, prio] = run(RunOptions(
                config=config, law='computed_torque', case=cases[hz], mode='lockstep',
                bag=work / f'lockstep_{hz:g}_{prio}', mass_error=0.10, com_error=0.05, rate_hz=hz,
                realtime_priority=prio))
        pings[prio] = [before, pingpong(prio)]
    locks = {hz: all_locks[hz, 0] for hz in LOCKSTEP_RATES}
    # for each node's CPU a step: the 200 Hz run less a shorter one at the same rate, so start-up
    # cancels out and every step does the same work (the recorder's /tf is per state at 200 Hz,
    # every fifth at 1 kHz)
    short = run(RunOptions(config=config, law='computed_torque', case='fast', mode='lockstep',
                           bag=work / 'lockstep_short', mass_error=0.10, com_error=0.05,
                           rate_hz=200.0)) if config == CONFIG else locks[1000.0]
    ping_before, ping_after = pings[0]
    lock = locks[200.0]
    rt_cfg = _realtime_params(a.seconds, work, config)
    # the lockstep reference of the realtime rows: the same long case, in the same run
    ref = run(RunOptions(config=rt_cfg, law='computed_torque', case='bench', mode='lockstep',
                         bag=work / 'ref',
                         mass_error=0.10, com_error=0.05))
    lock_tip = ref['tracking']['max_tip_error']
    out_rows: dict[str, dict] = {}
    for name in rows:
        hogs, prio, rate = ROWS[name]
        procs = _hogs(hogs)
        steal0, wall0 = steal_ms(), time.monotonic()
        try:
            s = run(RunOptions(config=rt_cfg, law='computed_torque', case='bench', mode='realtime',
                               bag=work / name, mass_error=0.10, com_error=0.05, realtime_priority=prio,
                               rate_hz=rate))
        finally:
            for p in procs:
                p.kill()
                p.wait()
        steal = (steal_ms() - steal0) / (time.monotonic() - wall0)
        out_rows[name] = _row(s, lock_tip if rate == 200.0 else s['offline_tracking']['max_tip_error'])
        out_rows[name]['steal_ms_per_s'] = steal
        out_rows[name]['reference'] = 'lockstep' if rate == 200.0 else 'offline sampled at 1 kHz (= lockstep)'
    rate = (ping_before + ping_after) / 2
    floors = {}
    floor_us = {hz: compute_floor_us(config, cases[hz], hz) for hz in LOCKSTEP_RATES}
    for (hz, prio), summary in all_locks.items():
        f = dict(floor_us[hz], rate_hz=hz, priority=prio)
        f['round_trip_us'] = 2e6 / sum(pings[prio])
        f['floor_us'] = f['round_trip_us'] + f['plant_step_us'] + f['law_update_us']
        f['step_us'] = 1e6 / summary['steps_per_second']
        f['ratio_to_floor'] = f['step_us'] / f['floor_us']
        f['real_time_factor'] = summary['steps_per_second'] / hz
        f['offline_max_abs_diff_q'] = summary['offline_max_abs_diff']['q']
        floors[f'{hz:g}' + (f'_prio{prio}' if prio else '')] = f
    res = {
        'config': str(config),
        'pingpong_round_trips_per_s': rate,
        'pingpong_before_after': [ping_before, ping_after],
        'pingpong_by_priority': pings,
        'lockstep_steps_per_s': lock['steps_per_second'],
        'lockstep_ratio_to_pingpong': lock['steps_per_second'] / rate if rate else None,
        'lockstep_real_time_factor': lock['steps_per_second'] / 200.0,
        'lockstep_offline_max_abs_diff_q': lock['offline_max_abs_diff']['q'],
        'lockstep_floor': floors,
        'lockstep_reference_max_tip_error': lock_tip, 'seconds': a.seconds,
        'realtime_rows': out_rows,
    }
    # each node's CPU a lockstep step, against the round trip of the same run: the difference of
    # two runs of different lengths (see `short`)
    long_run, short_run = sorted((locks[200.0], short), key=lambda r: -int(r['tracking']['steps']))
    extra = max(1, int(long_run['tracking']['steps']) - int(short_run['tracking']['steps']))
    res['node_cpu_us_per_step'] = {
        n: 1e6 * (float(st.get('cpu_s', 0.0)) - float(short_run['node_stats'].get(n, {}).get('cpu_s', 0.0)))
        / extra for n, st in long_run['node_stats'].items()}
    res['startup'] = _startup(a.startup) if a.startup else {}
    res['targets'] = {f"lockstep_{f['rate_hz']:g}hz{f'_prio{prio}' if (prio := f['priority']) else ''}"
                      '_within_1.25x_floor': bool(f['ratio_to_floor'] <= 1.25) for f in floors.values()}
    if res['startup']:
        res['targets']['main_job_under_2.5s'] = res['startup']['main_job_s'] < 2.5
        res['targets']['stack_first_state_under_1s'] = res['startup']['stack_first_state_s'] < 1.0
    for name, r in out_rows.items():
        res['targets'][f'{name}_on_time_999_and_tip_within_1.2x'] = bool(
            (r['on_time'] or 0) >= 0.999 and r['tip_ratio_to_lockstep'] <= 1.2)
    if a.json:
        print(json.dumps(res, indent=1, default=float))
        return 0
    print(f"config {config.name}")
    print(f"ping-pong baseline: {rate:.0f} round trips/s (mean of {ping_before:.0f} before and "
          f"{ping_after:.0f} after the lockstep run)")
    for f in floors.values():
        prio = f" priority {f['priority']}" if f['priority'] else ''
        print(f"lockstep {f['rate_hz']:g} Hz{prio}: {f['step_us']:.0f} us a step "
              f"({f['real_time_factor']:.2f}x real time) = "
              f"x{f['ratio_to_floor']:.2f} of the floor {f['floor_us']:.0f} us (round trip "
              f"{f['round_trip_us']:.0f} + Plant.step {f['plant_step_us']:.0f} + update "
              f"{f['law_update_us']:.0f}); max |q - offline| {f['offline_max_abs_diff_q']:.1e}")
    print(f"realtime rows, {a.seconds:.0f} s each; lockstep reference max tip error {lock_tip:.3e} m")
    print(f"{'row':<8} {'tip err m':>10} {'x lock':>7} {'peak tau1':>9} {'on time':>8} "
          f"{'lat p50/p99 ms':>15} "
          f"{'tick p50/p99/max ms':>20} {'safe':>5} {'missed':>6} {'steal ms/s':>10}  verdict")
    for name, r in out_rows.items():
        lat, tk = r['latency_ms'], r['tick_lateness_ms']
        print(f"{name:<8} {r['max_tip_error']:>10.3e} {r['tip_ratio_to_lockstep']:>7.2f} "
              f"{r['peak_torque'][0]:>9.1f} "
              f"{(r['on_time'] or 0) * 100:>7.2f}% {lat['p50']:>7.2f}/{lat['p99']:<7.2f} "
              f"{tk['p50']:>6.2f}/{tk['p99']:.2f}/{tk['max']:<7.2f} {r['safe_steps']:>5} "
              f"{r['missed_ticks']:>6} "
              f"{r['steal_ms_per_s']:>10.1f}  "
              f"{r['verdict']}")
    rt = floors['200']['round_trip_us']
    print('node CPU a lockstep step (the longer of two lockstep runs less the shorter): ' + ', '.join(
        f'{n} {us:.0f} us (x{us / rt:.2f} of a round trip)' for n, us in res['node_cpu_us_per_step'].items()))
    if res['startup']:
        st = res['startup']
        print(f"start-up, median of {a.startup}: main job {st['main_job_s']:.2f} s "
              f"(x{st['main_job_ratio']:.1f} of python -c 'import rclpy', {st['import_rclpy_s']:.2f} s); "
              f"Stack(...) to first state "
              f"{st['stack_first_state_s']:.2f} s (x{st['stack_ratio']:.1f})")
    for k, ok in res['targets'].items():
        print(f'target {k}: {"PASS" if ok else "FAIL"}')
    return 0


def _startup(repeat: int) -> dict[str, float]:
    """bench_startup's rows with the fork server (a new one each Stack), median of `repeat`."""
    import statistics

    from bench.bench_startup import MAIN_JOB, _stack_times, _timed
    domain = ros_env.allocate_domain_id()
    try:
        env = ros_env.ros_environment(domain)
        os.environ.update({k: env[k] for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')})
        repo = Path(__file__).resolve().parent.parent
        base = statistics.median(_timed([sys.executable, '-c', 'import rclpy'], env) for _ in range(repeat))
        with tempfile.TemporaryDirectory() as tmp:
            job = statistics.median(_timed([str(repo / '.venv' / 'bin' / 'robot-control'), *MAIN_JOB, '--bag',
                                            str(Path(tmp) / f'bag{i}')], env) for i in range(repeat))
        first = statistics.median(_stack_times('fork', False)[0] for _ in range(repeat))
    finally:
        ros_env.release_domain_id(domain)
    return {'import_rclpy_s': base, 'main_job_s': job, 'main_job_ratio': job / base,
            'stack_first_state_s': first, 'stack_ratio': first / base}


if __name__ == '__main__':
    raise SystemExit(main())

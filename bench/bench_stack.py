"""Stack benchmark (not a test): lockstep throughput and realtime timing, over real DDS.

- lockstep: steps per second of the full stack (recorder running) on the lecture's 2R,
  against a bare rclpy ping-pong between two processes measured in the same run (the mean
  of one just before and one just after the lockstep run)
  (target: >= 60 % of the ping-pong round-trip rate, i.e. >= 5x real time).
- realtime over --seconds (default 60): state period jitter (p50, p99, max),
  state-to-command latency (p50, p99), fraction of commands that arrived before the next
  state (target 99.9 %), CPU per node. Times are the recorder's log times (DDS reception).

    .venv/bin/python bench/bench_stack.py [--seconds 60] [--json]
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.pingpong import measure_pingpong  # noqa: E402
from robot_control import ros_env  # noqa: E402
from robot_control.runner import RunOptions, run  # noqa: E402

CONFIG = Path(__file__).resolve().parent.parent / 'config' / 'lecture_2r.yaml'


def _realtime_params(seconds: float, work: Path) -> Path:
    """The lecture file with a case as long as the benchmark (repeated up-and-down moves)."""
    import yaml
    data = yaml.safe_load(CONFIG.read_text())
    p = data['/**']['ros__parameters']['trajectory']
    moves = max(1, int(round(seconds / 2.0)))
    pts = [0.0, 0.55] + [0.0, 1.45, 0.0, 0.55] * moves
    p['points'], p['cases'] = pts, {'bench': 2.0 * moves}
    out = work / 'bench.yaml'
    out.write_text(yaml.safe_dump(data))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--seconds', type=float, default=60.0)
    ap.add_argument('--json', action='store_true')
    a = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix='rc_bench_'))

    def pingpong() -> float:
        domain = ros_env.allocate_domain_id()
        try:
            return float(measure_pingpong(5.0, ros_env.ros_environment(domain))['rate_hz'])
        finally:
            ros_env.release_domain_id(domain)

    # the baseline either side of the lockstep run: this VM's ping-pong rate drifts (860 to
    # 2223 round trips/s seen in one evening), so one measurement can be far off the other
    ping_before = pingpong()
    lock = run(RunOptions(config=CONFIG, law='computed_torque', case='fast', mode='lockstep',
                          bag=work / 'lockstep', mass_error=0.10, com_error=0.05))
    ping_after = pingpong()
    rt_cfg = _realtime_params(a.seconds, work)
    rt = run(RunOptions(config=rt_cfg, law='computed_torque', case='bench', mode='realtime', bag=work / 'realtime',
                        mass_error=0.10, com_error=0.05, compare_offline=False))
    rate = (ping_before + ping_after) / 2
    res = {
        'pingpong_round_trips_per_s': rate,
        'pingpong_before_after': [ping_before, ping_after],
        'lockstep_steps_per_s': lock['steps_per_second'],
        'lockstep_ratio_to_pingpong': lock['steps_per_second'] / rate if rate else None,
        'lockstep_real_time_factor': lock['steps_per_second'] / 200.0,
        'lockstep_offline_max_abs_diff_q': lock['offline_max_abs_diff']['q'],
        'realtime': rt['timing'], 'realtime_steps': rt['tracking']['steps'],
        'realtime_max_joint_error': rt['tracking']['max_joint_error'],
        'cpu_s_per_node': {n: s.get('cpu_s') for n, s in rt['node_stats'].items()},
        'realtime_wall_s': rt['wall_time_s'],
        'all_recorded': lock['messages']['all_recorded'] and rt['messages']['all_recorded'],
    }
    res['targets'] = {'lockstep_at_least_60pct_of_pingpong': bool(res['lockstep_ratio_to_pingpong']
                                                                  and res['lockstep_ratio_to_pingpong'] >= 0.6),
                      'realtime_on_time_999': rt['timing'].get('on_time_fraction', 0.0) >= 0.999}
    if a.json:
        print(json.dumps(res, indent=1, default=float))
        return 0
    print(f"ping-pong baseline: {rate:.0f} round trips/s (mean of {ping_before:.0f} before and "
          f"{ping_after:.0f} after the lockstep run)")
    print(f"lockstep: {res['lockstep_steps_per_s']:.0f} steps/s = x{res['lockstep_ratio_to_pingpong']:.2f} of ping-pong, "
          f"{res['lockstep_real_time_factor']:.2f}x real time; max |q - offline| {res['lockstep_offline_max_abs_diff_q']:.1e}")
    t = rt['timing']
    j, lat = t.get('period_jitter_s', {}), t.get('state_to_command_latency_s', {})
    print(f"realtime {a.seconds:.0f} s ({res['realtime_steps']} steps): period jitter p50 {j.get('p50', 0) * 1e3:.3f} ms, "
          f"p99 {j.get('p99', 0) * 1e3:.3f} ms, max {j.get('max', 0) * 1e3:.3f} ms")
    print(f"  state->command latency p50 {lat.get('p50', 0) * 1e3:.3f} ms, p99 {lat.get('p99', 0) * 1e3:.3f} ms; "
          f"on time {t.get('on_time_fraction', 0) * 100:.2f} %; max |e_q| {res['realtime_max_joint_error']:.2e} rad")
    print('  CPU per node (s over the run): ' + ', '.join(f'{n} {c:.1f}' for n, c in res['cpu_s_per_node'].items()
                                                          if c is not None))
    for k, ok in res['targets'].items():
        print(f'target {k}: {"PASS" if ok else "FAIL"}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())

"""Cost of diagnostics on the control loop (not a test): short realtime runs with and without.

Runs the lecture's 2R fast case (computed torque, 10 %/5 % model error) as a realtime stack
(robot_control.testing.Stack) for --seconds, alternately with every node's 1 Hz diagnostics
on and off (`ROBOT_CONTROL_DIAGNOSTICS=off`: no timer), --repeats times each, and prints per
run and pooled: on-time fraction, state -> command latency p50/p99 and tick lateness p99 (the
plant's clock), the controller's compute p99, CPU time per node, and how many diagnostics
messages the test node got. Ratios: with / without, measured in the same invocation.
Normal scheduling unless --priority.

    nice -n 10 .venv/bin/python bench/bench_diagnostics.py [--seconds 3] [--repeats 2] [--json]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from robot_control.testing import Stack, collect_qos  # noqa: E402

CONFIG = Path(__file__).resolve().parent.parent / 'config' / 'lecture_2r.yaml'
NODES = ('sim_plant', 'computed_torque_controller', 'trajectory_publisher', 'bag_recorder')


def one_run(seconds: float, diagnostics: bool, priority: int) -> dict[str, float]:
    os.environ['ROBOT_CONTROL_DIAGNOSTICS'] = 'on' if diagnostics else 'off'   # the children inherit it
    from diagnostic_msgs.msg import DiagnosticArray
    with Stack(CONFIG, case='fast', law='computed_torque', mode='realtime', mass_error=0.10, com_error=0.05,
               duration=seconds, realtime_priority=priority) as stack:
        diag = stack.node.collect(DiagnosticArray, '/diagnostics', collect_qos())
        stack.wait_done()
        p, c = stack.stats['sim_plant'], stack.stats['computed_torque_controller']
        return {'on_time': p['on_time_fraction'], 'states': p['states'], 'safe_steps': p['safe_steps'],
                'latency_p50_ms': p['command_latency_us']['p50'] / 1e3,
                'latency_p99_ms': p['command_latency_us']['p99'] / 1e3,
                'tick_late_p99_ms': p['tick_lateness_us']['p99'] / 1e3,
                'compute_p99_us': c['compute_us']['p99'],
                'cpu_s': sum(stack.stats[n].get('cpu_s', 0.0) for n in NODES),
                'diagnostics_msgs': len(diag)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seconds', type=float, default=3.0)
    ap.add_argument('--repeats', type=int, default=2)
    ap.add_argument('--priority', type=int, default=0, help='SCHED_FIFO of the plant and controller (0: off)')
    ap.add_argument('--json', action='store_true')
    a = ap.parse_args()
    runs: list[tuple[str, dict[str, float]]] = []
    for _ in range(a.repeats):
        for on in (True, False):
            runs.append(('with' if on else 'without', one_run(a.seconds, on, a.priority)))
    pooled: dict[str, dict[str, float]] = {}
    for label in ('with', 'without'):
        rs = [r for lab, r in runs if lab == label]
        states = sum(r['states'] for r in rs)
        pooled[label] = {'on_time': sum(r['on_time'] * r['states'] for r in rs) / states,
                         'latency_p99_ms': max(r['latency_p99_ms'] for r in rs),
                         'latency_p50_ms': sum(r['latency_p50_ms'] for r in rs) / len(rs),
                         'compute_p99_us': max(r['compute_p99_us'] for r in rs),
                         'cpu_s_per_s': sum(r['cpu_s'] for r in rs) / (len(rs) * a.seconds),
                         'safe_steps': sum(r['safe_steps'] for r in rs), 'states': states,
                         'diagnostics_msgs': sum(r['diagnostics_msgs'] for r in rs)}
    w, wo = pooled['with'], pooled['without']
    ratios = {k: (w[k] / wo[k] if wo[k] else float('nan'))
              for k in ('on_time', 'latency_p50_ms', 'latency_p99_ms', 'compute_p99_us', 'cpu_s_per_s')}
    if a.json:
        print(json.dumps({'runs': runs, 'pooled': pooled, 'ratios_with_over_without': ratios}, indent=1))
        return 0
    print(f'diagnostics on/off, realtime {a.seconds:g} s runs x{a.repeats} each, priority '
          f'{a.priority or "off"}:')
    for label, r in runs:
        print(f"  {label:<8} on time {100 * r['on_time']:6.2f} %  latency p50/p99 {r['latency_p50_ms']:.2f}/"
              f"{r['latency_p99_ms']:.2f} ms  tick late p99 {r['tick_late_p99_ms']:.2f} ms  compute p99 "
              f"{r['compute_p99_us']:.0f} us  cpu {r['cpu_s']:.2f} s  safe {r['safe_steps']}  "
              f"diagnostics msgs {r['diagnostics_msgs']}")
    for label, r in pooled.items():
        print(f"  pooled {label:<8} on time {100 * r['on_time']:.2f} % of {r['states']}  latency p99 "
              f"{r['latency_p99_ms']:.2f} ms  cpu {r['cpu_s_per_s']:.2f} s/s  safe steps {r['safe_steps']}")
    print('  ratios with / without: ' + ', '.join(f'{k} {v:.3f}' for k, v in ratios.items()))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())

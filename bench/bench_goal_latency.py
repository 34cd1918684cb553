"""Goal-to-first-command latency (not a test): how long from publishing a trajectory goal until
the controller's first command computed from it reaches a subscriber.

A realtime stack (robot_control.testing.Stack, the lecture's 2R arm, computed torque) runs the
fast case and then holds its end point; this process sends --goals goals (stamp 0: start now;
one cubic point 0.3 s ahead, +-0.05 rad, zero end velocity) to the trajectory publisher's
~/joint_trajectory, one every 0.5 s, and times on its own clock, for each goal:
- goal -> 'accepted' on ~/goal_status;
- goal -> the first effort command computed from the goal (the first ~/controller_state whose
  reference velocity is not zero, matched by stamp to its command; the arm holds at rest before).
Baselines measured in the same run: the loop's own state -> command latency (the plant's stats,
on its clock) and one control period. Normal scheduling unless --priority.

    nice -n 10 .venv/bin/python bench/bench_goal_latency.py [--goals 8] [--priority 0] [--json]
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from robot_control.testing import Stack, collect_qos  # noqa: E402

CONFIG = Path(__file__).resolve().parent.parent / 'config' / 'lecture_2r.yaml'
CTL = 'computed_torque_controller'


def goal(names: list[str], q: np.ndarray, t: float):
    from builtin_interfaces.msg import Duration
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
    msg = JointTrajectory()
    msg.joint_names = names
    pt = JointTrajectoryPoint(positions=[float(x) for x in q], velocities=[0.0] * len(q))
    sec = math.floor(t)
    pt.time_from_start = Duration(sec=int(sec), nanosec=int(round((t - sec) * 1e9)))
    msg.points = [pt]
    return msg


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--goals', type=int, default=8)
    ap.add_argument('--priority', type=int, default=0, help='SCHED_FIFO of the plant and controller (0: off)')
    ap.add_argument('--json', action='store_true')
    a = ap.parse_args()
    from diagnostic_msgs.msg import DiagnosticStatus
    from trajectory_msgs.msg import JointTrajectory

    from robot_control.ros.messages import command_stamp, stamp_ns
    from robot_control.ros.names import GOAL_QOS, GOAL_STATUS_QOS
    res: dict[str, list[float]] = {'accepted_ms': [], 'first_command_ms': []}
    with Stack(CONFIG, case='fast', law='computed_torque', mode='realtime', mass_error=0.10, com_error=0.05,
               duration=0.0, realtime_priority=a.priority, hold=True) as stack:
        node = stack.node
        cs = node.collect(JointTrajectory, f'/{CTL}/controller_state', collect_qos())
        status = node.collect(DiagnosticStatus, '/trajectory_publisher/goal_status', GOAL_STATUS_QOS)
        pub = node.publisher(JointTrajectory, '/trajectory_publisher/joint_trajectory', GOAL_QOS)
        node.wait_matched(cs, pub)
        stack.release()
        time.sleep(2.8)                      # the fast case (2 s) is over: the arm holds its end point
        names = list(stack.model.joint_names)
        for i in range(a.goals):
            q = np.array(stack.states.msgs[-1].position)
            n_cs, n_status = len(cs), len(status)
            t0 = time.monotonic()
            pub.publish(goal(names, q + (0.05 if i % 2 == 0 else -0.05), 0.3))
            # the waits below run within this iteration, so their lambdas may read its variables
            acc = status.wait(lambda m: next((s for s in m[n_status:]  # noqa: B023
                                              if 'accepted' in s.message), None), 10.0, 'accepted')
            with status.cond:
                t_acc = next(t for t, s in status.items[n_status:] if s is acc)
            first = cs.wait(lambda m: next((x for x in m[n_cs:]  # noqa: B023
                                            if np.any(np.array(x.points[0].velocities) != 0.0)), None),
                            10.0, 'the goal\'s first controller state')
            stamp = stamp_ns(first.header.stamp)
            stack.commands.wait(lambda m: any(command_stamp(c) == stamp for c in m), 5.0, 'its command')  # noqa: B023
            with stack.commands.cond:
                t_cmd = next(t for t, c in stack.commands.items if command_stamp(c) == stamp)
            res['accepted_ms'].append((t_acc - t0) * 1e3)
            res['first_command_ms'].append((t_cmd - t0) * 1e3)
            time.sleep(max(0.0, 0.5 - (time.monotonic() - t0)))
        stack.stop()
        plant = stack.stats['sim_plant']
    loop = plant['command_latency_us']
    period_ms = 5.0
    out = {k: {'p50': float(np.percentile(v, 50)), 'max': float(np.max(v)), 'n': len(v)} for k,
           v in res.items()}
    out['baseline'] = {'state_to_command_p50_ms': loop['p50'] / 1e3,
                       'state_to_command_p99_ms': loop['p99'] / 1e3,
                       'period_ms': period_ms}
    out['ratios'] = {'first_command_p50_over_loop_p50': out['first_command_ms']['p50'] / (loop['p50'] / 1e3),
                     'first_command_p50_over_period': out['first_command_ms']['p50'] / period_ms}
    out['plant'] = {k: plant.get(k) for k in ('states', 'safe_steps', 'on_time_fraction', 'late_commands')}
    if a.json:
        print(json.dumps(out, indent=1))
        return 0
    print(f'goal -> first command, realtime stack, {a.goals} goals, priority {a.priority or "off"}:')
    for k in ('accepted_ms', 'first_command_ms'):
        r = out[k]
        print(f"  goal -> {k[:-3].replace('_', ' '):<14} p50 {r['p50']:6.2f} ms  max {r['max']:6.2f} ms  "
              f"(n={r['n']})")
    b = out['baseline']
    print(f"  baseline, same run: state -> command p50 {b['state_to_command_p50_ms']:.2f} ms, p99 "
          f"{b['state_to_command_p99_ms']:.2f} ms; period {period_ms:g} ms")
    print(f"  ratio: goal -> first command p50 = {out['ratios']['first_command_p50_over_loop_p50']:.1f}x "
          "the loop's "
          f"state -> command p50, {out['ratios']['first_command_p50_over_period']:.1f} periods")
    print(f"  plant: {out['plant']}")
    return 0


if __name__ == '__main__':
    raise SystemExit(main())

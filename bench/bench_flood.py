"""Flood benchmark (not a test): what a flood of malformed messages costs the control loop.

Each row is one runner stack (computed torque with the 10 % / 5 % model error on repeated
lecture moves); a flooder process publishes malformed messages at `--rate` (default 3000
msg/s) on one topic for `--flood-seconds`. Per row: safe steps, commands on time, tip error
and CPU, against the no-flood row. The flood kinds and every column: ``--help``
(``_EPILOG``); results in docs/benchmarks.md.

    .venv/bin/python bench/bench_flood.py [--seconds 14] [--flood-seconds 10] [--rows ...] [--json]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from robot_control.ros import env as ros_env  # noqa: E402

CONFIG = Path(__file__).resolve().parent.parent / 'config' / 'lecture_2r.yaml'
JOINTS = ['joint1', 'joint2']
HUGE = 100_000
KINDS = ('states', 'commands', 'setpoints')
ROWS = {  # name -> (mode, flood kind or None)
    'rt_none': ('realtime', None), 'rt_states': ('realtime', 'states'),
        'rt_commands': ('realtime', 'commands'),
    'rt_setpoints': ('realtime', 'setpoints'), 'lock_none': ('lockstep', None),
        'lock_states': ('lockstep', 'states'),
}


# --- the malformed messages ------------------------------------------------------------------

def bad_messages(kind: str) -> tuple[Any, list[Any], Any]:
    """(message type, small malformed messages to cycle through, the huge one)."""
    from builtin_interfaces.msg import Time
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
    stamp = Time(sec=0, nanosec=1)
    nan = math.nan
    if kind == 'states':
        def js(names: list[str], pos: list[float], vel: list[float]) -> JointState:
            m = JointState(name=names, position=pos, velocity=vel)
            m.header.stamp = stamp
            return m
        small = [js(['a', 'b'], [0.1, 0.2], [0.0, 0.0]), js(JOINTS, [0.1, 0.2, 0.3], [0.0, 0.0]),
                 js(JOINTS, [nan, 0.2], [0.0, 0.0]), js(JOINTS + ['joint3'], [0.1] * 3, [0.0] * 3),
                 js(JOINTS, [0.1, 0.2], [math.inf, 0.0]), js(['joint1', 'joint1'], [0.1, 0.2], [0.0, 0.0])]
        return JointState, small, js([f'j{i}' for i in range(HUGE)], [0.0] * HUGE, [0.0] * HUGE)
    if kind == 'commands':
        def cmd(data: list[float], label: str | None) -> Float64MultiArray:
            m = Float64MultiArray(data=data)
            if label is not None:
                m.layout.dim = [MultiArrayDimension(label=label, size=len(data), stride=len(data))]
            return m
        small = [cmd([1.0, 2.0, 3.0], 'state_stamp_ns=1'), cmd([nan, 0.0], 'state_stamp_ns=1'),
                 cmd([1.0], None), cmd([0.0, math.inf], 'garbage'), cmd([1.0, 2.0], 'state_stamp_ns=1'),
                 cmd([1.0, 2.0], None)]
        return Float64MultiArray, small, cmd([0.0] * HUGE, 'state_stamp_ns=1')

    def sp(names: list[str], pos: list[float], points: int = 1) -> JointTrajectory:
        m = JointTrajectory(joint_names=names)
        m.header.stamp = stamp
        m.points = [JointTrajectoryPoint(positions=pos, velocities=[0.0] * len(pos),
                                         accelerations=[0.0] * len(pos))
                    for _ in range(points)]
        return m
    small = [sp(['a', 'b'], [0.1, 0.2]), sp(JOINTS, [0.1, 0.2, 0.3]), sp(JOINTS, [nan, 0.2]),
             sp(JOINTS, [0.1, 0.2], points=2), sp(JOINTS + ['joint3'], [0.1] * 3)]
    return JointTrajectory, small, sp([f'j{i}' for i in range(HUGE)], [0.0] * HUGE)


def flooder(kind: str, rate: float, seconds: float) -> int:
    """Publish malformed `kind` messages at `rate` for `seconds`, from the plant's first state on."""
    import signal

    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState

    from robot_control.ros.names import COMMAND_TOPIC, SETPOINT_TOPIC, STATE_TOPIC
    ros_env.require_loopback()
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stop: list[int] = []  # the driver stops a flooder that outlives its run with SIGTERM: say what was sent
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    node = rclpy.create_node(f'flooder_{os.getpid()}')
    msg_type, small, huge = bad_messages(kind)
    topic = {'states': STATE_TOPIC, 'commands': COMMAND_TOPIC, 'setpoints': SETPOINT_TOPIC}[kind]
    seen: list[bool] = []
    node.create_subscription(JointState, STATE_TOPIC, lambda m: seen.append(list(m.name) == JOINTS),
                             QoSProfile(depth=10))
    pub = node.create_publisher(msg_type, topic, QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    while not any(seen) and not stop:  # the plant has started stepping
        rclpy.spin_once(node, timeout_sec=0.05)
    time.sleep(0.5)
    t0 = time.monotonic()
    sent = huge_sent = 0
    next_huge = t0 + 0.5
    while (now := time.monotonic()) < t0 + seconds and not stop:
        due = int((now - t0) * rate) - sent
        for _ in range(max(0, due)):
            pub.publish(small[sent % len(small)])
            sent += 1
        if now >= next_huge:
            pub.publish(huge)
            huge_sent, next_huge = huge_sent + 1, next_huge + 1.0
        time.sleep(0.002)
    print(json.dumps({'sent': sent + huge_sent, 'huge': huge_sent, 'seconds': time.monotonic() - t0}),
          flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


# --- the in-process cost of a rejection -------------------------------------------------------

def rejection_cost_us(n: int = 2000) -> dict[str, dict[str, float]]:
    """us per rejected message, from serialized bytes: the old path (deserialise, then check)
    and the node's receive path as it is now (robot_control.ros.messages), per kind."""
    from rclpy.serialization import deserialize_message, serialize_message

    from robot_control.ros import messages as m
    out: dict[str, dict[str, float]] = {}
    checks: dict[str, Callable[[Any], Any]] = {
        'states': lambda msg: m.joint_state_arrays(msg, JOINTS),
        'setpoints': lambda msg: m.setpoints_from_msg(msg, JOINTS)}
    receive = {'states': getattr(m, 'receive_joint_state', None),
               'setpoints': getattr(m, 'receive_setpoints', None)}
    for kind in ('states', 'setpoints'):
        msg_type, small, huge = bad_messages(kind)
        for label, msgs, reps in (('small', small, n), ('huge', [huge], 5)):
            raws = [serialize_message(x) for x in msgs]

            def old(raw: bytes) -> None:
                try:
                    checks[kind](deserialize_message(raw, msg_type))  # noqa: B023 (old/new run within this iteration)
                except m.InputError:
                    pass

            def new(raw: bytes) -> None:
                try:
                    receive[kind](raw, JOINTS)  # type: ignore[misc]  # noqa: B023
                except m.InputError:
                    pass
            row: dict[str, float] = {'bytes': float(max(len(r) for r in raws))}
            for name, fn in (('deserialise_then_check', old), ('receive_path', new)):
                if name == 'receive_path' and receive[kind] is None:
                    continue
                t0 = time.perf_counter()
                for i in range(reps):
                    fn(raws[i % len(raws)])
                row[name] = (time.perf_counter() - t0) / reps * 1e6
            out[f'{kind}_{label}'] = row
    return out


# --- the stack rows ---------------------------------------------------------------------------

def long_case(seconds: float, work: Path) -> Path:
    """The lecture file with a case `seconds` long (repeated up-and-down moves), as bench_stack."""
    import yaml
    data = yaml.safe_load(CONFIG.read_text())
    p = data['/**']['ros__parameters']['trajectory']
    moves = max(1, int(round(seconds / 2.0)))
    p['points'], p['cases'] = [0.0, 0.55] + [0.0, 1.45, 0.0, 0.55] * moves, {'bench': 2.0 * moves}
    out = work / 'bench.yaml'
    out.write_text(yaml.safe_dump(data))
    return out


def stack_row(cfg: Path, mode: str, kind: str | None, work: Path, name: str, rate: float,
              flood_s: float) -> dict[str, Any]:
    from robot_control.launch.runner import RunError, RunOptions, run
    procs: list[subprocess.Popen[bytes]] = []

    def start_flooder(domain: int) -> None:
        if kind is not None:
            procs.append(subprocess.Popen(
                [sys.executable, __file__, '--flooder', kind, '--rate', str(rate), '--flood-seconds',
                 str(flood_s)],
                env=ros_env.ros_environment(domain), stdout=subprocess.PIPE))
    try:
        s = run(RunOptions(config=cfg, law='computed_torque', case='bench', mode=mode, bag=work / name,
                           mass_error=0.10, com_error=0.05, on_start=start_flooder))
    except RunError as exc:
        return {'error': str(exc)[:300]}
    finally:
        sent: dict[str, Any] = {}
        for p in procs:
            p.terminate()
            try:
                out, _ = p.communicate(timeout=5.0)
                sent = json.loads(out.decode().strip().splitlines()[-1]) if out.strip() else {}
            except (subprocess.TimeoutExpired, ValueError):
                p.kill()
                p.wait()
    st, h, tr = s['node_stats'], s['health'], s['tracking']
    wall = s['wall_time_s']
    ctl, plant, traj = (st.get(n, {})
                        for n in ('computed_torque_controller', 'sim_plant', 'trajectory_publisher'))
    return {'mode': mode, 'flood': kind, 'sent': sent.get('sent', 0), 'flood_s': sent.get('seconds', 0.0),
            'safe_steps': h['safe_steps'], 'timeouts': h['timeouts'], 'steps': tr['steps'],
            'on_time': plant.get('on_time_fraction'), 'max_tip_error': tr['max_tip_error'],
            'wall_s': wall, 'cpu_s': {'controller': ctl.get('cpu_s', 0.0), 'plant': plant.get('cpu_s', 0.0),
                                       'trajectory': traj.get('cpu_s', 0.0)},
            'rejected': {'controller': ctl.get('rejected_states', 0) + ctl.get('rejected_setpoints', 0),
                         'plant': plant.get('rejected_commands', 0) + plant.get('unpaired_commands', 0),
                         'trajectory': traj.get('rejected_states', 0) + traj.get('implausible_states', 0)},
            'offline_max_abs_diff_q': s.get('offline_max_abs_diff', {}).get('q'), 'verdict': h['verdict']}


#: The details of the module docstring, shown by --help.
_EPILOG = """\
Each row is one runner stack (`robot_control.launch.runner.run`: four node processes on a private
loopback domain, the plant and the controller at SCHED_FIFO 50 in realtime), computed torque
with the 10 % / 5 % model error on repeated lecture moves. A flooder process (this file with
`--flooder KIND`, on the run's domain, started from the runner's `on_start`) waits for the
plant's first state, then publishes malformed messages at `--rate` (default 3000 msg/s) on
one topic for `--flood-seconds`:

- states: /joint_states with wrong names, wrong lengths, NaN, and one huge one (10^5 names)
  a second; stamped 1 ns, a stamp no real state has, so the bag's analysis keeps real states;
- commands: /effort_controller/commands with wrong lengths, NaN, no or unknown state stamps,
  and one huge one (10^5 values) a second;
- setpoints: /desired_trajectory with wrong names, wrong lengths, NaN, two points, and one
  huge one (10^5 names) a second.

Per row: safe steps, commands on time at the plant, max tip error and its ratio to the
no-flood row of the same mode in the same run, CPU per second of wall time of the controller,
the plant and the trajectory publisher, and the node's extra CPU per rejected message
(flood row minus no-flood row). Lockstep rows also give max |q - offline|. The micro
table: us per rejected message of the receive path in this process (deserialise and check,
or the size check first), on the serialized bytes the flooder sends.
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, epilog=_EPILOG,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--flooder', choices=KINDS, help=argparse.SUPPRESS)
    ap.add_argument('--rate', type=float, default=3000.0)
    ap.add_argument('--seconds', type=float, default=14.0, help='case length of each row (sim time)')
    ap.add_argument('--flood-seconds', type=float, default=10.0)
    ap.add_argument('--rows', default=','.join(ROWS), help=f'comma-separated subset of {list(ROWS)}')
    ap.add_argument('--json', action='store_true')
    a = ap.parse_args()
    if a.flooder:
        return flooder(a.flooder, a.rate, a.flood_seconds)
    rows = [r for r in a.rows.split(',') if r]
    if any(r not in ROWS for r in rows):
        ap.error(f'unknown rows; choose from {list(ROWS)}')
    work = Path(tempfile.mkdtemp(prefix='rc_flood_'))
    cfg = long_case(a.seconds, work)
    micro = rejection_cost_us()
    out: dict[str, dict[str, Any]] = {}
    for name in rows:
        mode, kind = ROWS[name]
        # lockstep runs about 2x real time: flood the whole stepping time
        out[name] = stack_row(cfg, mode, kind, work, name, a.rate,
                              a.flood_seconds if mode == 'realtime' else 60.0)
    for r in out.values():  # ratios to the no-flood row of the same mode, same run
        base = out.get('rt_none' if r.get('mode') == 'realtime' else 'lock_none')
        if 'error' in r or not base or 'error' in base:
            continue
        r['tip_ratio'] = r['max_tip_error'] / base['max_tip_error']
        r['cpu_per_s'] = {k: v / r['wall_s'] for k, v in r['cpu_s'].items()}
        r['extra_us_per_rejected'] = {
            k: (r['cpu_s'][k] - base['cpu_s'][k] * r['wall_s'] / base['wall_s']) / r['rejected'][k] * 1e6
            for k in r['rejected'] if r['rejected'][k] > 100}
    if a.json:
        print(json.dumps({'micro_us_per_rejected': micro, 'rows': out}, indent=1, default=float))
        return 0
    print('us per rejected message in this process (from serialized bytes):')
    for k, v in micro.items():
        print(f"  {k:<16} {v['bytes']:>9.0f} B  deserialise+check {v['deserialise_then_check']:>9.1f} us"
              + (f"  receive path {v['receive_path']:>8.1f} us" if 'receive_path' in v else ''))
    print(f"{'row':<13} {'sent/s':>7} {'safe':>5} {'on time':>8} {'tip err m':>10} {'x none':>7} "
          f"{'cpu/s ctl/plant/traj':>21} {'rejected ctl/plant/traj':>24} {'us/rej':>14} {'|dq| off':>9}")
    for name, r in out.items():
        if 'error' in r:
            print(f'{name:<13} failed: {r["error"]}')
            continue
        cps = r.get('cpu_per_s', {})
        rej = r['rejected']
        per = r.get('extra_us_per_rejected', {})
        print(f"{name:<13} {r['sent'] / max(r['flood_s'], 1e-9):>7.0f} {r['safe_steps']:>5} "
              f"{(r['on_time'] or 0) * 100:>7.2f}% {r['max_tip_error']:>10.3e} "
              f"{r.get('tip_ratio', math.nan):>7.2f} "
              f"{cps.get('controller', 0):>7.2f}/{cps.get('plant', 0):.2f}/{cps.get('trajectory', 0):.2f} "
              f"{rej['controller']:>8}/{rej['plant']}/{rej['trajectory']} "
              f"{'/'.join(f'{v:.0f}' for v in per.values()) or '-':>14} "
              f"{r['offline_max_abs_diff_q'] if r['offline_max_abs_diff_q'] is not None else math.nan:>9.1e}")
    return 0


if __name__ == '__main__':
    raise SystemExit(main())

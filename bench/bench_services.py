"""Service latency benchmark (not a test): parameter requests to every node of a running stack.

A realtime stack runs the lecture's moves for --seconds (SCHED_FIFO, as the runner runs it)
on a private loopback domain; this process sends `get_parameters` requests to each of its
four nodes in turn and, as the baseline measured in the same run, to a bare `rclpy.spin`
node on the same domain. Prints p50/p99/max round-trip latency per node and the ratio of
the p99 to the bare node's (target: p99 under 20 ms).

    .venv/bin/python bench/bench_services.py [--seconds 20] [--json]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.bench_stack import _realtime_params  # noqa: E402
from robot_control import ros_env  # noqa: E402

NODES = ('sim_plant', 'computed_torque_controller', 'trajectory_publisher', 'bag_recorder', 'bare_rclpy_node')
ONE_SHOT = 'bare (spin_until_future_complete)'
BARE = ('import rclpy\nfrom rclpy.executors import ExternalShutdownException\nrclpy.init()\n'
        'n = rclpy.create_node("bare_rclpy_node")\ntry:\n    rclpy.spin(n)\n'
        'except (KeyboardInterrupt, ExternalShutdownException):\n    pass\n')


def _round_trip(client: Any) -> float:
    """One get_parameters round trip in ms (2000 when no answer within 2 s): the request is
    sent from this thread, the response taken by the executor spinning in the background."""
    from rcl_interfaces.srv import GetParameters
    done = threading.Event()
    t0 = time.perf_counter()
    fut = client.call_async(GetParameters.Request(names=['use_sim_time']))
    fut.add_done_callback(lambda _f: done.set())
    ok = done.wait(2.0)
    return (time.perf_counter() - t0) * 1e3 if ok else 2000.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seconds', type=float, default=20.0)
    ap.add_argument('--json', action='store_true')
    a = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix='rc_bench_srv_'))
    domain = ros_env.allocate_domain_id()
    env = ros_env.ros_environment(domain)
    os.environ.update({k: env[k] for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID', 'RMW_IMPLEMENTATION',
                                           'FASTRTPS_DEFAULT_PROFILES_FILE', 'AMENT_PREFIX_PATH')})
    cfg = _realtime_params(a.seconds + 10.0, work)
    bare = subprocess.Popen([sys.executable, '-c', BARE], env=env)
    stack = subprocess.Popen([sys.executable, '-m', 'robot_control.cli', 'run', str(cfg), '--case', 'bench',
                              '--mode', 'realtime', '--domain-id', str(domain), '--no-compare', '--allow-degraded',
                              '--bag', str(work / 'bag')], env=env, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL)
    import rclpy
    from rcl_interfaces.srv import GetParameters
    from rclpy.executors import SingleThreadedExecutor
    rclpy.init()
    node = rclpy.create_node('bench_services_client')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    one_shot_node = rclpy.create_node('bench_services_one_shot_client')
    one_shot = SingleThreadedExecutor()
    one_shot.add_node(one_shot_node)
    one_shot_client = one_shot_node.create_client(GetParameters, '/bare_rclpy_node/get_parameters')
    lat: dict[str, list[float]] = {n: [] for n in (*NODES, ONE_SHOT)}
    try:
        clients = {n: node.create_client(GetParameters, f'/{n}/get_parameters') for n in NODES}
        deadline = time.monotonic() + 60
        for n, c in clients.items():
            while not c.wait_for_service(timeout_sec=0.5):
                if time.monotonic() > deadline:
                    raise SystemExit(f'no {n}/get_parameters service within 60 s')
        one_shot_client.wait_for_service(timeout_sec=10.0)
        spinner = threading.Thread(target=executor.spin, daemon=True)
        spinner.start()
        time.sleep(2.0)  # the run is moving by now
        end = time.monotonic() + a.seconds
        while time.monotonic() < end and stack.poll() is None:
            for n, c in clients.items():
                lat[n].append(_round_trip(c))
                time.sleep(0.005)
            time.sleep(0.02)
            # the one-shot client, on the bare node: one spin_until_future_complete per request
            t0 = time.perf_counter()
            fut = one_shot_client.call_async(GetParameters.Request(names=['use_sim_time']))
            one_shot.spin_until_future_complete(fut, timeout_sec=2.0)
            lat[ONE_SHOT].append((time.perf_counter() - t0) * 1e3 if fut.done() else 2000.0)
            time.sleep(0.02)
        executor.shutdown(timeout_sec=2.0)
        spinner.join(timeout=2.0)
    finally:
        node.destroy_node()
        one_shot_node.destroy_node()
        rclpy.try_shutdown()
        for p in (stack, bare):
            p.send_signal(__import__('signal').SIGINT)
            try:
                p.wait(30)
            except subprocess.TimeoutExpired:
                p.kill()
        ros_env.release_domain_id(domain)
    import numpy as np
    res = {n: {'p50': float(np.percentile(v, 50)), 'p99': float(np.percentile(v, 99)), 'max': float(np.max(v)),
               'n': len(v)} for n, v in lat.items() if v}
    base = res.get('bare_rclpy_node', {}).get('p99') or 1.0
    for r in res.values():
        r['p99_ratio_to_bare'] = r['p99'] / base
    if a.json:
        print(json.dumps(res, indent=1))
        return 0
    print(f"get_parameters round trip while a realtime stack runs ({a.seconds:g} s), ms:")
    for n, r in res.items():
        print(f"  {n:<34} p50 {r['p50']:6.2f}  p99 {r['p99']:6.2f}  max {r['max']:7.2f}  "
              f"(p99 {r['p99_ratio_to_bare']:.1f}x bare, n={r['n']})")
    ok = all(r['p99'] < 20.0 for n, r in res.items() if n in NODES and n != 'bare_rclpy_node')
    print(f'target p99 < 20 ms on every stack node: {"PASS" if ok else "FAIL"}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())

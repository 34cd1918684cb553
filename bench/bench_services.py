"""Service latency benchmark (not a test): parameter and graph requests to every node of a running stack.

A realtime stack runs the lecture's moves for --seconds (SCHED_FIFO, as the runner runs it)
on a private loopback domain; this process sends `get_parameters` and `list_parameters`
(rcl_interfaces) and `get_type_description` (type_description_interfaces, the graph's type
query every Jazzy node serves) requests to each of its four nodes in turn and, as the
baseline measured in the same run, to a bare `rclpy.spin` node on the same domain. Prints
p50/p99/max round-trip latency per node and service and the ratio of the p99 to the bare
node's for the same service (target: p99 under 20 ms).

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
from robot_control.ros import env as ros_env  # noqa: E402

NODES = ('sim_plant', 'computed_torque_controller', 'trajectory_publisher', 'bag_recorder', 'bare_rclpy_node')
ONE_SHOT = 'bare (spin_until_future_complete)'
BARE = ('import rclpy\nfrom rclpy.executors import ExternalShutdownException\nrclpy.init()\n'
        'n = rclpy.create_node("bare_rclpy_node")\ntry:\n    rclpy.spin(n)\n'
        'except (KeyboardInterrupt, ExternalShutdownException):\n    pass\n')


def _services() -> dict[str, tuple[Any, Any]]:
    """service name -> (type, a request)."""
    from rcl_interfaces.srv import GetParameters, ListParameters
    from type_description_interfaces.srv import GetTypeDescription

    from robot_control.bag.msgdefs import type_description_hash
    return {'get_parameters': (GetParameters, GetParameters.Request(names=['use_sim_time'])),
            'list_parameters': (ListParameters, ListParameters.Request()),
            'get_type_description': (GetTypeDescription, GetTypeDescription.Request(
                type_name='sensor_msgs/msg/JointState',
                                                                                    type_hash=type_description_hash('sensor_msgs/msg/JointState'),
                include_type_sources=False))}


def _round_trip(client: Any, request: Any) -> float:
    """One round trip in ms (2000 when no answer within 2 s): the request is sent from this
    thread, the response taken by the executor spinning in the background."""
    done = threading.Event()
    t0 = time.perf_counter()
    fut = client.call_async(request)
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
    os.environ.update({k: env[k]
                       for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID', 'RMW_IMPLEMENTATION',
                                           'FASTRTPS_DEFAULT_PROFILES_FILE', 'AMENT_PREFIX_PATH')})
    cfg = _realtime_params(a.seconds + 10.0, work)
    bare = subprocess.Popen([sys.executable, '-c', BARE], env=env)
    stack = subprocess.Popen([sys.executable, '-m', 'robot_control.cli.main', 'run', str(cfg), '--case',
                              'bench',
                              '--mode', 'realtime', '--domain-id', str(domain), '--no-compare',
                              '--allow-degraded',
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
    services = _services()
    rows = [(n, srv) for srv in services for n in NODES]
    lat: dict[tuple[str, str], list[float]] = {r: [] for r in (*rows, (ONE_SHOT, 'get_parameters'))}
    try:
        clients = {(n, srv): node.create_client(services[srv][0], f'/{n}/{srv}') for n, srv in rows}
        deadline = time.monotonic() + 60
        for (n, srv), c in clients.items():
            while not c.wait_for_service(timeout_sec=0.5):
                if time.monotonic() > deadline:
                    raise SystemExit(f'no {n}/{srv} service within 60 s')
        one_shot_client.wait_for_service(timeout_sec=10.0)
        spinner = threading.Thread(target=executor.spin, daemon=True)
        spinner.start()
        time.sleep(2.0)  # the run is moving by now
        end = time.monotonic() + a.seconds
        while time.monotonic() < end and stack.poll() is None:
            for (n, srv), c in clients.items():
                lat[(n, srv)].append(_round_trip(c, services[srv][1]))
                time.sleep(0.005)
            time.sleep(0.02)
            # the one-shot client, on the bare node: one spin_until_future_complete per request
            t0 = time.perf_counter()
            fut = one_shot_client.call_async(GetParameters.Request(names=['use_sim_time']))
            one_shot.spin_until_future_complete(fut, timeout_sec=2.0)
            lat[(ONE_SHOT,
                 'get_parameters')].append((time.perf_counter() - t0) * 1e3 if fut.done() else 2000.0)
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
    res = {f'{n} {srv}': {'node': n, 'service': srv, 'p50': float(np.percentile(v, 50)),
                           'p99': float(np.percentile(v, 99)), 'max': float(np.max(v)), 'n': len(v)}
           for (n, srv), v in lat.items() if v}
    for r in res.values():
        base = res.get(f"bare_rclpy_node {r['service']}", {}).get('p99') or 1.0
        r['p99_ratio_to_bare'] = r['p99'] / base
    if a.json:
        print(json.dumps(res, indent=1))
        return 0
    print(f"service round trips while a realtime stack runs ({a.seconds:g} s), ms:")
    for key, r in res.items():
        print(f"  {key:<58} p50 {r['p50']:6.2f}  p99 {r['p99']:6.2f}  max {r['max']:7.2f}  "
              f"(p99 {r['p99_ratio_to_bare']:.1f}x bare, n={r['n']})")
    ok = all(r['p99'] < 20.0 for r in res.values() if r['node'] in NODES and r['node'] != 'bare_rclpy_node')
    print(f'target p99 < 20 ms on every stack node and service: {"PASS" if ok else "FAIL"}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())

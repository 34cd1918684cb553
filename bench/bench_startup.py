"""Start-up benchmark (not a test): how long the stack takes to start, against bare Python.

Rows, each the median (and min) of --repeat runs, with the ratio to the baseline measured in
the same run, ``python -c "import rclpy"`` (what any rclpy process pays):

- ``main job``: the README's first command after set-up (``robot-control run
  config/lecture_2r.yaml --law computed_torque --case fast --mode lockstep --mass-error 0.10
  --com-error 0.05``), wall time end to end, as a subprocess;
- ``Stack to first state``: ``robot_control.testing.Stack(...)`` entered until the test node
  holds the plant's first state, in this process (a fresh fork server each repeat unless
  --warm), and ``Stack stop``: ``stop()`` until every node has exited;
- each of those with ``ROBOT_CONTROL_SPAWN=exec`` (every node exec'd), to show the fork
  server's share.

    .venv/bin/python bench/bench_startup.py [--repeat 5] [--warm] [--json]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from robot_control.launch import forkserver  # noqa: E402
from robot_control.ros import env as ros_env  # noqa: E402

MAIN_JOB = ['run', 'config/lecture_2r.yaml', '--law', 'computed_torque', '--case', 'fast', '--mode',
            'lockstep', '--mass-error', '0.10', '--com-error', '0.05']


def _timed(cmd: list[str], env: dict[str, str]) -> float:
    t0 = time.monotonic()
    subprocess.run(cmd, cwd=REPO, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.monotonic() - t0


def _stack_times(spawn: str, warm: bool) -> tuple[float, float]:
    from robot_control.testing import Stack
    os.environ['ROBOT_CONTROL_SPAWN'] = spawn
    if not warm:
        for server in list(forkserver._servers.values()):
            server.close()
        forkserver._servers.clear()
    t0 = time.monotonic()
    with Stack('lecture_2r.yaml', case='fast', duration=0.0) as stack:
        first = time.monotonic() - t0
        t1 = time.monotonic()
        stack.stop()
        return first, time.monotonic() - t1


def _row(name: str, samples: list[float], base: float) -> dict[str, float | str]:
    med = statistics.median(samples)
    return {'row': name, 'median_s': med, 'min_s': min(samples), 'ratio_to_import_rclpy': med / base}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n', 1)[0])
    ap.add_argument('--repeat', type=int, default=5)
    ap.add_argument('--warm', action='store_true', help='keep one fork server across the Stack repeats')
    ap.add_argument('--json', action='store_true')
    a = ap.parse_args()
    domain = ros_env.allocate_domain_id()
    env = ros_env.ros_environment(domain)
    os.environ.update({k: env[k] for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')})
    py = str(REPO / '.venv' / 'bin' / 'python')
    rows = []
    try:
        base = [_timed([py, '-c', 'import rclpy'], env) for _ in range(a.repeat)]
        rows.append(_row('python -c "import rclpy" (baseline)', base, statistics.median(base)))
        for spawn in ('fork', 'exec'):
            job_env = dict(env, ROBOT_CONTROL_SPAWN=spawn)
            with tempfile.TemporaryDirectory() as tmp:
                job = [_timed([str(REPO / '.venv' / 'bin' / 'robot-control'), *MAIN_JOB, '--bag',
                               str(Path(tmp) / f'bag{i}')], job_env) for i in range(a.repeat)]
            rows.append(_row(f'main job end to end ({spawn})', job, statistics.median(base)))
            firsts, stops = zip(*(_stack_times(spawn, a.warm) for _ in range(a.repeat)), strict=True)
            rows.append(_row(f'Stack(...) to first state ({spawn})', list(firsts), statistics.median(base)))
            rows.append(_row(f'Stack stop ({spawn})', list(stops), statistics.median(base)))
    finally:
        ros_env.release_domain_id(domain)
    if a.json:
        print(json.dumps(rows, indent=1))
    else:
        print(f'{"row":42s} {"median s":>9s} {"min s":>7s} {"x import rclpy":>15s}')
        for r in rows:
            print(f'{r["row"]:42s} {r["median_s"]:9.3f} {r["min_s"]:7.3f} {r["ratio_to_import_rclpy"]:15.1f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())

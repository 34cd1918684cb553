"""The live Foxglove view's cost to the loop (not a test): realtime at 200 Hz with and without
`robot-control view`, the same case in the same run, in interleaved pairs.

Each run is the lecture 2R's long realtime case (bench_stack's, `--seconds` long) at realtime
priority `--priority`. In a "with" run the view joins the run's domain before the nodes start,
and a client of our own (test/support/foxglove_client.py) subscribes to the states and
transforms and counts them over the run's middle. It prints the plant's on-time fraction and
latency per run, the ratio of the on-time fractions (with / without; the target is >= 0.999),
and the client's states and transform sets per second.

    .venv/bin/python bench/bench_view.py [--seconds 20] [--pairs 2] [--priority 50] [--json]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / 'test'))

from support.foxglove_client import URL_LINE, FoxgloveClient  # noqa: E402

from bench.bench_stack import CONFIG, _realtime_params  # noqa: E402
from robot_control.launch.runner import RunOptions, run  # noqa: E402
from robot_control.ros import env as ros_env  # noqa: E402


def _client_rates(url: str, seconds: float, out: dict[str, Any], stop: threading.Event) -> None:
    """Subscribe, then count states and transform sets over the run's middle (wall rate)."""
    client = FoxgloveClient(url)
    try:
        client.wait_channels(['/joint_states', '/tf'], timeout=60.0)
        client.subscribe(['/joint_states', '/tf'])
        while not client.received('/joint_states') and not stop.is_set():
            time.sleep(0.05)
        time.sleep(min(2.0, seconds / 5))
        n0 = {t: len(client.received(t)) for t in ('/joint_states', '/tf')}
        t0 = time.monotonic()
        stop.wait(seconds / 2)
        dt = time.monotonic() - t0
        out.update({f'{t[1:]}_per_s': (len(client.received(t)) - n0[t]) / dt for t in n0})
    finally:
        client.close()


def one(cfg: Path, work: Path, name: str, priority: int, seconds: float, view: bool) -> dict[str, Any]:
    domain = ros_env.allocate_domain_id()
    proc = None
    client: dict[str, Any] = {}
    stop = threading.Event()
    counter = None
    try:
        if view:
            proc = subprocess.Popen([sys.executable, '-m', 'robot_control.cli.main', 'view', '--domain-id',
                                     str(domain), '--port', '0', '--stats-file', str(work / f'{name}.json')],
                                    stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                    env=ros_env.ros_environment(domain))
            assert proc.stdout is not None
            found = URL_LINE.search(proc.stdout.readline())
            assert found, proc.stdout.read()
            counter = threading.Thread(target=_client_rates, args=(found.group(1), seconds, client, stop))
            counter.start()
        s = run(RunOptions(config=cfg, law='computed_torque', case='bench', mode='realtime', bag=work / name,
                           mass_error=0.10, com_error=0.05, realtime_priority=priority, domain_id=domain))
    finally:
        stop.set()
        if counter is not None:
            counter.join(timeout=30)
        if proc is not None:
            proc.terminate()
            proc.communicate(timeout=30)
        ros_env.release_domain_id(domain)
    p = s['node_stats'].get('sim_plant', {})
    lat = p.get('command_latency_us', {})
    row = {'view': view, 'on_time': p.get('on_time_fraction'), 'states': p.get('states'),
           'latency_ms': {k: lat.get(k, 0.0) / 1e3 for k in ('p50', 'p99')},
           'safe_steps': s['health']['safe_steps'], 'max_tip_error': s['tracking']['max_tip_error'], **client}
    if view:
        row['view_stats'] = json.loads((work / f'{name}.json').read_text())
    return row


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seconds', type=float, default=20.0)
    ap.add_argument('--pairs', type=int, default=2)
    ap.add_argument('--priority', type=int, default=50)
    ap.add_argument('--json', action='store_true')
    a = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix='rc_bench_view_'))
    cfg = _realtime_params(a.seconds, work, CONFIG)
    rows = []
    for k in range(a.pairs):   # interleaved: without, with, without, with, ...
        for view in (False, True):
            rows.append(one(cfg, work, f'{"with" if view else "without"}_{k}', a.priority, a.seconds, view))
    without = [r['on_time'] for r in rows if not r['view']]
    with_view = [r['on_time'] for r in rows if r['view']]
    result = {'seconds': a.seconds, 'priority': a.priority, 'rows': rows,
              'on_time_without': sum(without) / len(without), 'on_time_with': sum(with_view) / len(with_view)}
    result['ratio'] = result['on_time_with'] / result['on_time_without']
    if a.json:
        print(json.dumps(result, indent=1))
        return 0
    print(f'realtime 200 Hz, {a.seconds:g} s runs, priority {a.priority}, {a.pairs} interleaved pairs')
    print('| run | on time | latency p50/p99 | safe steps | states/s at the client | tf sets/s '
          '| view dropped |')
    print('|---|---|---|---|---|---|---|')
    for r in rows:
        v = r.get('view_stats', {})
        print(f"| {'with' if r['view'] else 'without'} | {r['on_time'] * 100:.2f} % | "
              f"{r['latency_ms']['p50']:.2f}/{r['latency_ms']['p99']:.2f} ms | {r['safe_steps']} | "
              f"{r.get('joint_states_per_s', float('nan')):.1f} | {r.get('tf_per_s', float('nan')):.1f} | "
              f"{v.get('dropped', '')} |")
    print(f"on time with the view / without: {result['on_time_with'] * 100:.3f} % / "
          f"{result['on_time_without'] * 100:.3f} % = {result['ratio']:.4f} (target >= 0.999)")
    return 0


if __name__ == '__main__':
    raise SystemExit(main())

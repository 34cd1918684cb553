"""Soak benchmark (not a test): RSS of every node over a long lockstep run.

The four nodes run as `robot-control run` starts them, under computed torque with the
10 % / 5 % model error, for --steps plant steps (default 720,000: one hour of 200 Hz), and
VmRSS of each is sampled every --sample-period seconds. PASS when every node's RSS at the end
is within 5 % of its own at 10 % of the stepping (target: flat). How samples are placed and
what is checked instead of the bag: ``--help`` (``_EPILOG``); results in docs/benchmarks.md.

    nice -n 10 .venv/bin/python bench/bench_soak.py [--steps 720000] [--sample-period 2] \\
        [--json] [--json-out F]
    nice -n 10 .venv/bin/python bench/bench_soak.py --steps 20000    # smoke run, about a minute
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.bench_stack import _realtime_params  # noqa: E402
from robot_control.launch.runner import NODES, RunOptions, die_with_parent, stack_overrides, stop_nodes  # noqa: E402
from robot_control.params.config import case_duration, load_params  # noqa: E402
from robot_control.ros import env as ros_env  # noqa: E402

RATE_HZ = 200.0
FLAT = 0.05
#: what one sample cost in the lists the nodes kept before (a list slot + a float object)
LIST_BYTES_PER_SAMPLE = 8 + 24


def rss_kib(pid: int) -> int | None:
    """VmRSS of a process in KiB (None once it is gone)."""
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


class Sampler(threading.Thread):
    """Reads every node's VmRSS each period until stopped: [(monotonic time, {node: KiB})]."""

    def __init__(self, pids: dict[str, int], period: float) -> None:
        super().__init__(daemon=True)
        self.pids, self.period = pids, period
        self.samples: list[tuple[float, dict[str, int | None]]] = []
        self.stop_event = threading.Event()

    def run(self) -> None:
        while not self.stop_event.is_set():
            self.samples.append((time.monotonic(), {n: rss_kib(p) for n, p in self.pids.items()}))
            self.stop_event.wait(self.period)


def _tail(path: Path, n: int = 5) -> str:
    try:
        return '\n'.join(path.read_text(errors='replace').splitlines()[-n:])
    except OSError:
        return ''


def soak(steps: int, sample_period: float, work: Path) -> dict[str, Any]:
    seconds = steps / RATE_HZ
    cfg = _realtime_params(seconds, work)          # repeated up-and-down moves, 2 s each
    duration = case_duration(load_params(cfg), 'bench')
    opts = RunOptions(config=cfg, law='computed_torque', case='bench', mode='lockstep',
                      mass_error=0.10, com_error=0.05)
    stats_dir, bag = work / 'run', work / 'bag'
    stats_dir.mkdir()
    overrides = stack_overrides(opts, duration, stats_dir, bag)
    (work / 'overrides.yaml').write_text(yaml.safe_dump(overrides))
    domain = ros_env.allocate_domain_id()
    env = ros_env.ros_environment(domain)
    procs: dict[str, subprocess.Popen[bytes]] = {}
    logs = {n: stats_dir / f'{n}.log' for n in NODES}
    sampler: Sampler | None = None
    try:
        for name, module in NODES.items():   # the runner's command lines, in the runner's order
            cmd = [sys.executable, '-m', module, '--ros-args', '--params-file', str(cfg),
                   '--params-file', str(work / 'overrides.yaml')]
            if name != 'sim_plant':
                cmd += ['-p', 'use_sim_time:=true']
            with open(logs[name], 'wb') as log:
                procs[name] = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT,
                                               stdin=subprocess.DEVNULL, preexec_fn=die_with_parent)
        wall0 = time.monotonic()
        sampler = Sampler({n: p.pid for n, p in procs.items()}, sample_period)
        sampler.start()
        plant = procs['sim_plant']
        limit = 120.0 + duration * 20.0
        while plant.poll() is None:
            for name, p in procs.items():
                if name != 'sim_plant' and p.poll() is not None:
                    raise RuntimeError(f'{name} exited early with code {p.returncode}: {_tail(logs[name])}')
            if time.monotonic() - wall0 > limit:
                raise RuntimeError(f'sim_plant did not finish within {limit:.0f} s')
            time.sleep(0.05)
        plant_exit = time.monotonic()
        if plant.returncode != 0:
            raise RuntimeError(f'sim_plant exited with code {plant.returncode}: {_tail(logs["sim_plant"])}')
        time.sleep(0.3)  # let the last messages reach the recorder
        sampler.stop_event.set()
        sampler.join()
        codes = stop_nodes(procs)  # the runner's ending: SIGINT in its order, the recorder last
        wall = time.monotonic() - wall0
    finally:
        if sampler is not None:
            sampler.stop_event.set()
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
        ros_env.release_domain_id(domain)
    stats = {n: json.loads((stats_dir / f'{n}.json').read_text()) for n in NODES
             if (stats_dir / f'{n}.json').is_file()}
    ps, cs = stats['sim_plant'], stats['computed_torque_controller']
    stepping = float(ps['stepping_wall_s'])
    start = plant_exit - stepping
    frac = [((t - start) / stepping, rss) for t, rss in sampler.samples]
    during = [(f, r) for f, r in frac if 0.0 <= f <= 1.0 and all(v is not None for v in r.values())]
    if len(during) < 2:
        raise RuntimeError(f'only {len(during)} RSS samples while stepping; use a smaller --sample-period')
    at10 = min(during, key=lambda fr: abs(fr[0] - 0.10))
    end = during[-1]
    rows = {}
    for name in NODES:
        a, b = at10[1][name], end[1][name]
        assert a is not None and b is not None
        peak = max(r[name] or 0 for f, r in during if f >= at10[0])
        rows[name] = {'rss_at_10pct_kib': a, 'rss_end_kib': b, 'ratio': b / a, 'max_after_10pct_kib': peak,
                      'flat': abs(b / a - 1.0) <= FLAT}
    rec = stats['bag_recorder']
    published = {'joint_states': ps['states'], 'clock': ps['clock'],
                 'effort_controller/commands': cs['commands'],
                 'tracking_error': cs['tracking_error_messages'],
                 'desired_trajectory': stats['trajectory_publisher']['setpoint_messages']}
    recorded = {t: sum(c for topic, c in rec['topics'].items() if topic.endswith('/' + t)) for t in published}
    bag_bytes = sum(f.stat().st_size for f in bag.rglob('*') if f.is_file()) if bag.exists() else 0
    return {
        'steps': ps['states'] - 1, 'steps_planned': ps['steps_planned'], 'wall_s': wall,
            'stepping_wall_s': stepping,
        'steps_per_second': ps['states'] / stepping, 'domain_id': domain, 'samples': len(during),
        'at_10pct_fraction': at10[0], 'end_fraction': end[0], 'nodes': rows,
        'all_flat': all(r['flat'] for r in rows.values()),
        'exit_codes': codes, 'safe_steps': ps['safe_steps'], 'timeouts': ps['timeouts'],
        'unpaired_commands': ps['unpaired_commands'],
        'messages': {t: {'published': published[t], 'recorded': recorded[t]} for t in published},
        'all_recorded': all(published[t] == recorded[t] for t in published),
        'bag_bytes': bag_bytes,
        'compute_us': cs.get('compute_us'), 'step_us': ps.get('step_us'),
        'unbounded_lists_would_hold_bytes': {
            'computed_torque_controller (compute_us)': cs['commands'] * LIST_BYTES_PER_SAMPLE,
            'sim_plant (step_wall + latency_us)': (ps['states'] + ps['commands']) * LIST_BYTES_PER_SAMPLE},
        'rss_trace': [(round(f, 4), r) for f, r in during],
    }


#: The details of the module docstring, shown by --help.
_EPILOG = """\
The four nodes are started as `robot-control run` starts them (the runner's parameter
overrides, command lines and environment: loopback only, a private ROS_DOMAIN_ID), on
the lecture's 2R arm under computed torque with the 10 % / 5 % model error, following
repeated lecture moves for --steps plant steps (default 720,000: one hour of 200 Hz).
VmRSS of each node process is read from /proc/<pid>/status every --sample-period
seconds. The baseline, measured in the same run, is each node's own RSS at 10 % of the
stepping (start-up and the first warm-up are over by then); the verdict is the ratio
end / 10 %, PASS when every node is within 5 % (target: flat).

Where a sample falls in the run is judged by wall time (lockstep throughput is steady):
the stepping starts `stepping_wall_s` (the plant's own figure) before the plant exits.
"end" is the last sample taken before the plant finished stepping. The runner's bag
loading and offline comparison are skipped (an hour's bag is millions of messages);
instead each topic's published count (node stats) is checked against the recorder's
count. The bag goes to a temporary directory and is deleted afterwards (--keep-bag to
keep it).
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], epilog=_EPILOG,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--steps', type=int, default=720_000, help='plant steps (default 720000: 1 h of 200 Hz)')
    ap.add_argument('--sample-period', type=float, default=2.0, help='seconds between RSS samples')
    ap.add_argument('--keep-bag', action='store_true', help='keep the work directory (bag, logs, stats)')
    ap.add_argument('--json', action='store_true', help='print the result (with the RSS trace) as JSON')
    ap.add_argument('--json-out', type=Path, help='also write the JSON result here')
    a = ap.parse_args()
    if a.steps < 400 or a.sample_period <= 0:
        ap.error('--steps must be >= 400 and --sample-period > 0')
    work = Path(tempfile.mkdtemp(prefix='rc_bench_soak_'))
    try:
        res = soak(a.steps, a.sample_period, work)
    finally:
        if not a.keep_bag:
            shutil.rmtree(work, ignore_errors=True)
    res['work'] = str(work) if a.keep_bag else None
    if a.json_out:
        a.json_out.write_text(json.dumps(res, indent=1, default=float))
    if a.json:
        print(json.dumps(res, indent=1, default=float))
        return 0 if res['all_flat'] else 1
    print(f"soak: {res['steps']} lockstep steps ({res['steps'] / RATE_HZ / 3600:.2f} h of {RATE_HZ:g} Hz) in "
          f"{res['stepping_wall_s']:.0f} s of stepping, {res['wall_s']:.0f} s wall; "
          f"{res['steps_per_second']:.0f} steps/s; domain {res['domain_id']}")
    print(f"health: safe steps {res['safe_steps']}, timeouts {res['timeouts']}, unpaired "
          f"{res['unpaired_commands']}; "
          f"every message recorded: {res['all_recorded']}; bag {res['bag_bytes'] / 1e6:.0f} MB (deleted"
          f"{'' if not a.keep_bag else ': no, kept in ' + str(work)})")
    print(f"RSS samples while stepping: {res['samples']} (baseline at {res['at_10pct_fraction'] * 100:.1f} "
          "%, "
          f"end at {res['end_fraction'] * 100:.1f} % of the steps)")
    print(f"{'node':<28} {'RSS at 10 %':>12} {'RSS at end':>12} {'end/10 %':>9} {'max after 10 %':>15}")
    for name, r in res['nodes'].items():
        print(f"{name:<28} {r['rss_at_10pct_kib'] / 1024:>9.1f} MiB {r['rss_end_kib'] / 1024:>9.1f} MiB "
              f"{r['ratio']:>9.4f} {r['max_after_10pct_kib'] / 1024:>11.1f} MiB  "
              f"{'flat' if r['flat'] else 'GROWS'}")
    would = res['unbounded_lists_would_hold_bytes']
    print('the per-step sample lists kept before would hold: '
          + ', '.join(f'{k} {v / 1e6:.1f} MB' for k, v in would.items()))
    print(f"target every node flat within {FLAT * 100:g} % (end / 10 %): "
          f"{'PASS' if res['all_flat'] else 'FAIL'}")
    return 0 if res['all_flat'] else 1


if __name__ == '__main__':
    raise SystemExit(main())

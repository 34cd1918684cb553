"""Two-host benchmark (not a test): the stack across a veth link vs the same nodes on loopback.

Rows ``loopback``, ``one_ns_udp`` and ``two_ns`` (the plant in one network namespace, the
other three in a second, over a veth pair), the same case and node processes in one run;
each row gives latency, tick lateness, on-time fraction, safe steps and tip error, with ratios
to ``loopback``. Needs root (ip netns); the namespaces are removed at the end, also on failure
or Ctrl-C. The rows and columns in full: ``--help`` (``_EPILOG``); results in
docs/benchmarks.md.

    sudo .venv/bin/python bench/bench_two_hosts.py [--seconds 20] [--repeat 1] [--json] [--keep]
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / 'test' / 'stack'))

import test_two_hosts as th  # noqa: E402

from robot_control.launch import runner  # noqa: E402
from robot_control.results.analysis import load_run, sim_run_data, tracking_summary  # noqa: E402
from robot_control.ros import env as ros_env  # noqa: E402


class _Solo:
    """All four nodes in one namespace: a NetnsPair look-alike for start_split."""

    def __init__(self, ns: str) -> None:
        self.plant_ns = self.ctl_ns = ns


def _row(pair, env, work: Path, name: str, mode: str, config: Path, case: str) -> dict:
    d = work / name
    d.mkdir()
    opts = runner.RunOptions(config=config, law='computed_torque', case=case, mode=mode, bag=d / 'bag',
                             mass_error=0.10, com_error=0.05)
    procs = th.start_split(pair, opts, d, env)
    try:
        out = th.finish_split(procs, d, 300.0)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    plant = out['stats'].get('sim_plant', {})
    if not plant.get('completed'):
        raise RuntimeError(f'{name}: the plant did not complete: ' + out['logs']['sim_plant'][-800:])
    model, off, _ = th.offline_of(opts, d)
    data = load_run(d / 'bag', model)
    tip = tracking_summary(data)['max_tip_error'] / tracking_summary(
        sim_run_data(off, list(model.joint_names)))['max_tip_error']
    lat, tick = plant.get('command_latency_us', {}), plant.get('tick_lateness_us', {})
    row = {'latency_ms': {k: lat.get(k, 0.0) / 1e3 for k in ('p50', 'p99', 'max')},
           'tick_lateness_ms': {k: tick.get(k, 0.0) / 1e3 for k in ('p50', 'p99', 'max')},
           'on_time': plant.get('on_time_fraction'), 'safe_steps': plant.get('safe_steps'),
           'missed_ticks': plant.get('missed_ticks'), 'tip_ratio_to_offline': tip,
           'states': plant.get('states')}
    if mode == 'lockstep':
        n = min(len(off.q), len(data.q))
        row['max_abs_dq_offline'] = float(abs(off.q[:n] - data.q[:n]).max())
        row['steps_per_s'] = plant['states'] / plant['stepping_wall_s']
    return row


#: The details of the module docstring, shown by --help.
_EPILOG = """\
Rows, all in one run, the same case (computed torque with the 10 % / 5 % error on repeated
lecture moves, realtime 200 Hz, the runner's priorities) and the same node processes started
as the runner starts them (its params and overrides):

- ``loopback``: the four nodes in this namespace with the runner's environment (LOCALHOST,
  the shipped loopback profile; rmw_fastrtps adds shared memory for LOCALHOST);
- ``one_ns_udp``: the four nodes in one network namespace, SUBNET with the UDP-only network
  profile: the transport of the two-host row without the link;
- ``two_ns``: the plant in one namespace, the other three in the second, over the veth pair
  (test/stack/test_two_hosts.py's setup).

Each row: state-to-command latency p50/p99/max and tick lateness on the plant's clock, on-time
fraction, safe steps, missed ticks, tip error against offline; and the lockstep rate (steps/s,
fast case) of the loopback and two-namespace stacks; ratios to ``loopback``. Needs root (ip netns);
the namespaces are removed at the end, also on failure or Ctrl-C.

Tick lateness is the plant's own wake-up delay: where it is high in a row, the machine (not
the link) stalled the run; each row prints the 1-minute load average beside it.
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, epilog=_EPILOG,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--seconds', type=float, default=20.0, help='realtime case length per row')
    ap.add_argument('--repeat', type=int, default=1, help='rounds of the three rows, interleaved')
    ap.add_argument('--json', action='store_true')
    ap.add_argument('--keep', action='store_true', help='keep the bags and logs (printed folder)')
    a = ap.parse_args()
    why = th.netns_unavailable()
    if why:
        print(f'bench_two_hosts: {why}', file=sys.stderr)
        return 2
    work = Path(tempfile.mkdtemp(prefix='rc_bench_2h_'))
    cfg = th.long_config(work, a.seconds)
    domain = ros_env.allocate_domain_id()
    pair = th.NetnsPair(f'rc2hb_{os.getpid()}')
    res: dict = {'seconds': a.seconds, 'rows': {}, 'lockstep': {}}
    try:
        pair.create()
        net = th.network_env(domain)
        local = ros_env.ros_environment(domain)
        rows = {'loopback': (None, local), 'one_ns_udp': (_Solo(pair.ctl_ns), net), 'two_ns': (pair, net)}
        for name, (p, env) in (('loopback', rows['loopback']), ('two_ns', rows['two_ns'])):
            res['lockstep'][name] = _row(p, env, work, f'lock_{name}', 'lockstep', th.CONFIG, 'fast')
        for i in range(a.repeat):
            for name, (p, env) in rows.items():
                t0 = time.monotonic()
                r = _row(p, env, work, f'{name}_{i}', 'realtime', cfg, 'long')
                r['wall_s'] = time.monotonic() - t0
                r['load_1min'] = os.getloadavg()[0]  # this VM is shared: the load beside each row
                res['rows'].setdefault(name, []).append(r)
    finally:
        left = pair.destroy()
        ros_env.release_domain_id(domain)
        if left:
            print(f'bench_two_hosts: could not remove {left}', file=sys.stderr)
        if a.keep:
            res['work'] = str(work)
        else:
            shutil.rmtree(work, ignore_errors=True)
    base = res['rows']['loopback']
    for rs in res['rows'].values():
        for j, r in enumerate(rs):
            r['latency_ratio_to_loopback'] = {k: r['latency_ms'][k] / max(base[j]['latency_ms'][k], 1e-9)
                                              for k in ('p50', 'p99')}
    res['median_latency_ratio_to_loopback'] = {
        name: {k: statistics.median(r['latency_ratio_to_loopback'][k] for r in rs) for k in ('p50', 'p99')}
        for name, rs in res['rows'].items()}
    lk = res['lockstep']
    lk['two_ns']['steps_per_s_ratio_to_loopback'] = (lk['two_ns']['steps_per_s']
                                                     / lk['loopback']['steps_per_s'])
    if a.json:
        print(json.dumps(res, indent=1))
        return 0
    print(f'realtime 200 Hz, {a.seconds:g} s per row, computed torque 10 %/5 % error, priority 50/30')
    print('row          latency p50/p99/max ms   x loopback p50/p99   tick late p99/max ms  on time   '
          'safe  missed  tip/offline  load')
    for name, rs in res['rows'].items():
        for r in rs:
            L, T, R = r['latency_ms'], r['tick_lateness_ms'], r['latency_ratio_to_loopback']
            print(f'{name:12s} {L["p50"]:5.2f} / {L["p99"]:5.2f} / {L["max"]:6.2f}   '
                  f'{R["p50"]:5.2f} / {R["p99"]:5.2f}        '
                  f'{T["p99"]:5.2f} / {T["max"]:6.2f}       {r["on_time"] * 100:6.2f} %  '
                  f'{r["safe_steps"]:4d}  {r["missed_ticks"]:5d}   '
                  f'{r["tip_ratio_to_offline"]:9.2f}  {r["load_1min"]:5.1f}')
    print('median over rounds, x loopback p50/p99: ' + ', '.join(
        f'{n} {v["p50"]:.2f}/{v["p99"]:.2f}' for n, v in res['median_latency_ratio_to_loopback'].items()))
    print(f'lockstep fast case: loopback {lk["loopback"]["steps_per_s"]:.0f} steps/s, two namespaces '
          f'{lk["two_ns"]["steps_per_s"]:.0f} steps/s '
          f'({lk["two_ns"]["steps_per_s_ratio_to_loopback"]:.2f}x); '
          f'max |dq| vs offline {lk["loopback"]["max_abs_dq_offline"]:.1e} / '
          f'{lk["two_ns"]["max_abs_dq_offline"]:.1e}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())

"""Two hosts in network namespaces: the plant on one, the controller side on the other.

Two network namespaces joined by one veth pair (:class:`NetnsPair`), always removed at module
teardown. The plant runs in one; the controller, the trajectory publisher and the recorder run
in the other, with the runner's own parameters and overrides and the network opt-in
(``ROBOT_CONTROL_ALLOW_NETWORK=1``, SUBNET, a private non-zero domain): the exception the
environment rules allow, since nothing but the two namespaces can hear it. Fast DDS runs with
``config/fastdds_profile_network.xml``; checked: no node maps a ``/dev/shm`` segment, and the
data stops while the link is down.

Traffic never leaves the two namespaces: :class:`RootSniffer` counts such frames on every
interface of the root namespace during the whole module, and must count none. Skips with the
reason where namespaces cannot be made (not root, no ``ip``, no permission). See docs/safety.md.
"""
from __future__ import annotations

import ctypes
import json
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from robot_control.core.simulate import simulate  # noqa: E402
from robot_control.launch import runner  # noqa: E402
from robot_control.params.config import (  # noqa: E402
    build_law,
    build_model,
    build_trajectory,
    case_duration,
    estimate_model,
    load_params,
    param,
)
from robot_control.results.analysis import load_run, sim_run_data, tracking_summary  # noqa: E402
from robot_control.ros import env as ros_env  # noqa: E402

CONFIG = REPO / 'config' / 'lecture_2r.yaml'
NET_PREFIX = (10, 231)
pytestmark = pytest.mark.root


# --- the two namespaces ----------------------------------------------------------------------

def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(['ip', *args], capture_output=True, text=True, timeout=20, check=check)


def netns_unavailable() -> str:
    """'' if this process can make network namespaces, else why not."""
    if shutil.which('ip') is None:
        return 'no `ip` command (iproute2)'
    if os.geteuid() != 0:
        return f'network namespaces need root (CAP_SYS_ADMIN, CAP_NET_ADMIN); running as uid {os.geteuid()}'
    return ''


def remove_stale(prefix: str = 'rc2h') -> list[str]:
    """Remove namespaces a killed earlier run of this test left (``<prefix>_<pid>_*``, that pid
    gone); returns their names. A teardown that ran removed them already."""
    removed = []
    for line in _ip('netns', 'list', check=False).stdout.splitlines():
        name = line.split()[0] if line.split() else ''
        parts = name.split('_')
        if (len(parts) == 3 and parts[0] in (prefix, prefix + 'b') and parts[1].isdigit()
                and parts[2] in ('plant', 'ctl')):
            if not Path(f'/proc/{parts[1]}').exists():
                _ip('netns', 'del', name, check=False)
                removed.append(name)
    return removed


class NetnsPair:
    """Two namespaces ``<tag>_plant`` and ``<tag>_ctl`` joined by a veth pair, nothing else:
    10.231.<n>.1/30 and .2, no other interface but each namespace's own lo, no route out."""

    def __init__(self, tag: str | None = None) -> None:
        pid = os.getpid()
        self.tag = tag or f'rc2h_{pid}'
        self.plant_ns, self.ctl_ns = f'{self.tag}_plant', f'{self.tag}_ctl'
        short = f'{pid % 100000}'
        self.plant_if, self.ctl_if = f'rc2h{short}p', f'rc2h{short}c'  # <= 15 characters
        third = pid % 250 + 1
        self.plant_ip = f'{NET_PREFIX[0]}.{NET_PREFIX[1]}.{third}.1'
        self.ctl_ip = f'{NET_PREFIX[0]}.{NET_PREFIX[1]}.{third}.2'
        self.created: list[str] = []

    def create(self) -> None:
        for ns in (self.plant_ns, self.ctl_ns):
            _ip('netns', 'add', ns)
            self.created.append(ns)
        _ip('link', 'add', self.plant_if, 'type', 'veth', 'peer', 'name', self.ctl_if)
        for ns, dev, addr in ((self.plant_ns, self.plant_if, self.plant_ip),
                              (self.ctl_ns, self.ctl_if, self.ctl_ip)):
            _ip('link', 'set', dev, 'netns', ns)
            _ip('-n', ns, 'addr', 'add', f'{addr}/30', 'dev', dev)
            _ip('-n', ns, 'link', 'set', 'lo', 'up')
            _ip('-n', ns, 'link', 'set', dev, 'up')
            # multicast (SPDP) out of the veth: the namespace has no default route
            _ip('-n', ns, 'route', 'add', '224.0.0.0/4', 'dev', dev)

    def destroy(self) -> list[str]:
        """Remove everything made; returns what could not be removed (should be [])."""
        left = []
        for dev in (self.plant_if, self.ctl_if):  # only if it never reached its namespace
            if _ip('link', 'show', dev, check=False).returncode == 0:
                _ip('link', 'del', dev, check=False)
        for ns in self.created:
            for pid in self.pids(ns):  # nothing of ours may keep it alive
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            if _ip('netns', 'del', ns, check=False).returncode != 0:
                left.append(ns)
        names = _ip('netns', 'list', check=False).stdout
        left += [ns for ns in self.created if ns in names.split()]
        left += [d for d in (self.plant_if, self.ctl_if) if _ip('link', 'show', d,
                                                                check=False).returncode == 0]
        return sorted(set(left))

    def pids(self, ns: str) -> list[int]:
        out = _ip('netns', 'pids', ns, check=False).stdout
        return [int(p) for p in out.split()]

    def links(self, ns: str) -> list[str]:
        return [ln.split(':')[1].strip().split('@')[0] for ln in _ip('-n', ns, '-o',
                                                                     'link').stdout.splitlines()]

    def set_link(self, up: bool) -> None:
        _ip('-n', self.plant_ns, 'link', 'set', self.plant_if, 'up' if up else 'down')

    def veth_counters(self) -> dict[str, dict[str, int]]:
        out = {}
        for ns, dev in ((self.plant_ns, self.plant_if), (self.ctl_ns, self.ctl_if)):
            info = json.loads(_ip('-n', ns, '-j', '-s', 'link', 'show', 'dev', dev).stdout)[0]
            st = info['stats64']
            out[dev] = {'rx_packets': st['rx']['packets'], 'tx_packets': st['tx']['packets']}
        return out


# --- what leaves the namespaces: a filtered packet socket in the root namespace -----------------

def _program(port_lo: int, port_hi: int) -> list[tuple[int, int, int, int]]:
    """Classic BPF on Ethernet frames: accept IPv4 with src or dst in 10.231/16, or UDP with dst
    port in [port_lo, port_hi]; drop the rest. (code, jt, jf, k).

    Not the source port: RTPS datagrams go to the domain's ports from whatever port the sender
    bound, and an ephemeral port (32768 up) can fall in a high domain's range. L45 counted 2380
    datagrams from 127.0.0.1:32776 (a send socket of another worker's stack) to domain 99's
    ports, beside domain 101's test, whose ports are 32650-32899."""
    net = (NET_PREFIX[0] << 24) | (NET_PREFIX[1] << 16)
    ACCEPT, DROP = 19, 20
    prog: list[tuple[int, int, int, int]] = []

    def jmp(code: int, k: int, t: int | None, f: int | None) -> None:
        i = len(prog)
        jt = 0 if t is None else t - i - 1
        jf = 0 if f is None else f - i - 1
        prog.append((code, jt, jf, k))
    prog.append((0x28, 0, 0, 12))                 # 0 ethertype
    jmp(0x15, 0x0800, None, DROP)                 # 1
    prog.append((0x20, 0, 0, 26))                 # 2 src ip
    prog.append((0x54, 0, 0, 0xffff0000))         # 3
    jmp(0x15, net, ACCEPT, None)                  # 4
    prog.append((0x20, 0, 0, 30))                 # 5 dst ip
    prog.append((0x54, 0, 0, 0xffff0000))         # 6
    jmp(0x15, net, ACCEPT, None)                  # 7
    prog.append((0x30, 0, 0, 23))                 # 8 protocol
    jmp(0x15, 17, None, DROP)                     # 9 UDP
    prog.append((0xb1, 0, 0, 14))                 # 10 x = IP header length
    prog.append((0x48, 0, 0, 16))                 # 11 dst port
    jmp(0x35, port_lo, None, DROP)                # 12 >= lo, else drop
    jmp(0x25, port_hi, DROP, ACCEPT)              # 13 > hi: drop, else accept
    while len(prog) < ACCEPT:
        prog.append((0x06, 0, 0, 0))              # 14-18 (not reached)
    prog.append((0x06, 0, 0, 0x40000))            # 19 accept
    prog.append((0x06, 0, 0, 0))                  # 20 drop
    return prog


class RootSniffer:
    """Counts, per interface of *this* (root) namespace, frames of the two-host test's traffic.

    A packet socket with a kernel filter for IPv4 to or from 10.231.0.0/16 or UDP to the test
    domain's RTPS ports, on every interface (lo, eth0, ...). The test checks it does count a
    datagram the test sends itself to one of those ports on 127.0.0.1, so it is seen to work."""

    def __init__(self, domain_id: int) -> None:
        rng = ros_env._domain_ports(domain_id)
        self.ports = (rng.start, rng.stop - 1)
        self.sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(0x0003))
        prog = _program(*self.ports)
        buf = ctypes.create_string_buffer(b''.join(struct.pack('HBBI', *ins) for ins in prog))
        self._buf = buf  # the kernel copies it, keep it alive anyway
        fprog = struct.pack('HL', len(prog), ctypes.addressof(buf))
        self.sock.setsockopt(socket.SOL_SOCKET, 26, fprog)  # SO_ATTACH_FILTER
        self.sock.setblocking(False)
        while True:  # frames queued before the filter was attached
            try:
                self.sock.recv(65535)
            except BlockingIOError:
                break
        self.sock.settimeout(0.2)
        self.counts: dict[str, int] = {}
        self.samples: list[str] = []
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name='root-sniffer', daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65535)
            except (TimeoutError, OSError):
                continue
            self.counts[addr[0]] = self.counts.get(addr[0], 0) + 1
            if len(self.samples) < 10 and len(data) >= 38:
                src, dst = socket.inet_ntoa(data[26:30]), socket.inet_ntoa(data[30:34])
                ihl = (data[14] & 0xf) * 4
                sp, dp = struct.unpack('!HH', data[14 + ihl:18 + ihl])
                self.samples.append(f'{addr[0]} {src}:{sp} -> {dst}:{dp}')

    def total(self) -> int:
        return sum(self.counts.values())

    def close(self) -> None:
        self._stop.set()
        self.thread.join(2.0)
        self.sock.close()


# --- the split stack ---------------------------------------------------------------------------

def network_env(domain_id: int) -> dict[str, str]:
    """The nodes' environment inside the namespaces: opted in to SUBNET, private domain, UDP only."""
    base = {k: v for k, v in os.environ.items() if k not in ('FASTRTPS_DEFAULT_PROFILES_FILE',
                                                           'FASTDDS_DEFAULT_PROFILES_FILE')}
    base['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SUBNET'
    env = ros_env.ros_environment(domain_id, base, allow_network=True)
    assert env['FASTRTPS_DEFAULT_PROFILES_FILE'].endswith('fastdds_profile_network.xml')
    return env


def long_config(work: Path, seconds: float) -> Path:
    """The lecture file with a case `long` of repeated up-and-down moves (as bench_stack)."""
    data = yaml.safe_load(CONFIG.read_text())
    p = data['/**']['ros__parameters']['trajectory']
    moves = max(1, int(round(seconds / 2.0)))
    p['points'] = [0.0, 0.55] + [0.0, 1.45, 0.0, 0.55] * moves
    p['cases'] = dict(p.get('cases', {}), long=2.0 * moves)
    out = work / 'long.yaml'
    out.write_text(yaml.safe_dump(data))
    return out


#: Fast DDS's shared-memory files: SHM transport segments and port queues (fastrtps_*) and
#: data-sharing pools (fast_datasharing_*); lttng-ust's tracing files are not DDS.
SHM_PREFIXES = ('/dev/shm/fastrtps_', '/dev/shm/fast_datasharing', '/dev/shm/sem.fastrtps_')


def shm_maps(pid: int) -> list[str]:
    """Fast DDS /dev/shm files the process maps or holds open (SHM segments and port files)."""
    found = set()
    try:
        for line in Path(f'/proc/{pid}/maps').read_text().splitlines():
            if any(pfx in line for pfx in SHM_PREFIXES):
                found.add(line.split()[-1])
        for fd in Path(f'/proc/{pid}/fd').iterdir():
            try:
                target = os.readlink(fd)
            except OSError:
                continue
            if target.startswith(SHM_PREFIXES):
                found.add(target)
    except OSError:
        pass
    return sorted(found)


def start_split(pair: NetnsPair | None, opts: runner.RunOptions, work: Path, env: dict[str, str],
                ) -> dict[str, subprocess.Popen[bytes]]:
    """The runner's four nodes, as the runner starts them (same params files and overrides), the
    plant in ``pair.plant_ns`` and the rest in ``pair.ctl_ns``; ``pair=None``: all here."""
    duration = case_duration(load_params(opts.config), opts.case)
    overrides = runner.stack_overrides(opts, duration, work, Path(opts.bag).resolve())
    (work / 'overrides.yaml').write_text(yaml.safe_dump(overrides))
    procs = {}
    for name, module in runner.NODES.items():
        prefix = [] if pair is None else ['ip', 'netns', 'exec',
                                          pair.plant_ns if name == 'sim_plant' else pair.ctl_ns]
        cmd = prefix + [sys.executable, '-m', module, '--ros-args', '--params-file',
                        str(Path(opts.config).resolve()),
                        '--params-file', str(work / 'overrides.yaml')]
        if opts.mode == 'lockstep' and name != 'sim_plant':
            cmd += ['-p', 'use_sim_time:=true']
        with open(work / f'{name}.log', 'wb') as log:
            procs[name] = subprocess.Popen(cmd, env=env, cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
                                           stdin=subprocess.DEVNULL, preexec_fn=runner.die_with_parent)
    return procs


def plant_started(work: Path) -> bool:
    """The plant heard the three nodes' ready: it is about to take its first step."""
    try:
        text = (work / 'sim_plant.log').read_text(errors='replace')
    except OSError:
        return False
    return sum(1 for ln in text.splitlines() if '/ready: ' in ln) >= 3


def finish_split(procs: dict[str, subprocess.Popen[bytes]], work: Path, timeout: float) -> dict[str, Any]:
    """Wait for the plant (bounded), stop the rest in the runner's order; the nodes' stats and exit codes."""
    try:
        procs['sim_plant'].wait(timeout)
    except subprocess.TimeoutExpired:
        pass
    else:
        time.sleep(0.3)  # the last messages reach the recorder, as in the runner
    codes = runner.stop_nodes(procs)
    logs = {n: (work / f'{n}.log').read_text(errors='replace') for n in procs}
    return {'codes': codes, 'stats': runner.read_stats(work), 'logs': logs}


def offline_of(opts: runner.RunOptions, work: Path) -> tuple[Any, Any, float]:
    """The offline sampled simulation of the run's case, built as the runner builds it."""
    duration = case_duration(load_params(opts.config), opts.case)
    eff = runner.effective_params(opts,
                                  runner.stack_overrides(opts, duration, work, Path(opts.bag).resolve()))
    true_model = build_model(eff)
    law = build_law(eff, estimate_model(eff, true_model))
    traj = build_trajectory(eff, true_model, opts.case)
    rate = float(param(eff, 'plant.rate_hz', 200.0))
    off = simulate(true_model, law, traj, duration, rate_hz=rate,
                   substeps=int(param(eff, 'plant.substeps', 10)),
                   feedforward=law.name == 'feedforward')
    return true_model, off, rate


def state_stamps(bag: Path) -> list[tuple[int, int]]:
    """(stamp, log time) of every recorded joint_states (ns), in bag order."""
    from robot_control.bag import BagReader
    from robot_control.results.analysis import _typestore
    store = _typestore()
    out = []
    with BagReader(bag) as reader:
        for m in reader.messages():
            if m.topic.endswith('/joint_states'):
                msg = store.deserialize_cdr(m.data, m.type_name)
                out.append((msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec, m.log_time_ns))
    return out


# --- fixtures ------------------------------------------------------------------------------------

@pytest.fixture(scope='module')
def two_hosts(tmp_path_factory: pytest.TempPathFactory):
    why = netns_unavailable()
    if why:
        pytest.skip(f'two-host test needs network namespaces: {why}')
    remove_stale()
    domain = ros_env.allocate_domain_id()  # private and non-zero, held by this process
    sniffer = None
    pair = NetnsPair()
    try:
        try:
            sniffer = RootSniffer(domain)
            pair.create()
        except (subprocess.CalledProcessError, PermissionError, OSError) as exc:
            err = getattr(exc, 'stderr', '') or str(exc)
            pytest.skip(f'two-host test: cannot create network namespaces and a veth pair, or the root '
                        f'namespace packet socket, here: {err.strip()}')
        yield {'pair': pair, 'domain': domain, 'sniffer': sniffer, 'env': network_env(domain),
               'work': tmp_path_factory.mktemp('two_hosts')}
    finally:
        left = pair.destroy()
        if sniffer is not None:
            sniffer.close()
        ros_env.release_domain_id(domain)
        after = _ip('netns', 'list', check=False).stdout
        assert not left and pair.tag not in after, f'left behind: {left}; ip netns list: {after}'


def _run_split(h: dict[str, Any], name: str, mode: str, config: Path = CONFIG, case: str = 'fast',
               during: Any = None, timeout: float = 60.0) -> dict[str, Any]:
    work = h['work'] / name
    work.mkdir()
    opts = runner.RunOptions(config=config, law='computed_torque', case=case, mode=mode, bag=work / 'bag',
                             mass_error=0.10, com_error=0.05)
    procs = start_split(h['pair'], opts, work, h['env'])
    shm: dict[str, list[str]] = {}
    try:
        deadline = time.monotonic() + 40
        while not plant_started(work) and time.monotonic() < deadline and procs['sim_plant'].poll() is None:
            time.sleep(0.05)
        time.sleep(0.3)
        shm = {n: shm_maps(p.pid) for n, p in procs.items()}
        extra = during(procs, work) if during is not None else None
        out = finish_split(procs, work, timeout)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    out.update(opts=opts, work=work, shm=shm, extra=extra, bag=work / 'bag')
    return out


def _explain(out: dict[str, Any]) -> str:
    return '\n'.join(f'--- {n} (exit {out["codes"].get(n)}):\n{log[-1500:]}'
                     for n, log in out['logs'].items())


# --- the tests ----------------------------------------------------------------------------------

def test_namespaces_hold_only_the_link(two_hosts):
    pair = two_hosts['pair']
    assert sorted(pair.links(pair.plant_ns)) == sorted(['lo', pair.plant_if])
    assert sorted(pair.links(pair.ctl_ns)) == sorted(['lo', pair.ctl_if])
    for ns in (pair.plant_ns, pair.ctl_ns):  # no way out: only the link's /30 and multicast
        routes = _ip('-n', ns, 'route', 'show').stdout
        assert 'default' not in routes, routes
    ping = subprocess.run(['ip', 'netns', 'exec', pair.ctl_ns, 'ping', '-c', '1', '-W', '2', pair.plant_ip],
                          capture_output=True, text=True, timeout=10) if shutil.which('ping') else None
    if ping is not None:
        assert ping.returncode == 0, ping.stdout + ping.stderr
    # the root namespace sniffer sees the test domain's ports on lo (so a zero count means something)
    s = two_hosts['sniffer']
    n0 = s.total()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as u:
        u.sendto(b'probe', ('127.0.0.1', s.ports[0] + 11))
    deadline = time.monotonic() + 3
    while s.total() == n0 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert s.total() > n0, 'the root-namespace packet filter saw its own probe datagram'
    s.counts.clear()
    s.samples.clear()


def test_shm_probe_sees_fast_dds_shared_memory_on_loopback(two_hosts):
    """The control for 'no /dev/shm segment' below: a node with the default loopback settings
    (where rmw_fastrtps adds shared memory) does map Fast DDS segments, and the probe sees them."""
    from support.stack import CHILD_ENV  # the session's loopback domain, not the two-host one
    talker = subprocess.Popen([sys.executable,
                               str(Path(__file__).resolve().parents[1] / 'support' / 'talker.py'),
                               '--timeout', '30'],
                              env=CHILD_ENV, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and 'READY' not in (talker.stdout.readline() or 'READY'):
            pass
        found = shm_maps(talker.pid)
    finally:
        talker.kill()
        talker.wait()
    assert any(f.startswith('/dev/shm/fastrtps_') for f in found), found


def test_lockstep_across_the_link_equals_offline(two_hosts):
    before = two_hosts['pair'].veth_counters()
    out = _run_split(two_hosts, 'lockstep', 'lockstep')
    assert all(c in runner.CLEAN_EXITS for c in out['codes'].values()), _explain(out)
    plant = out['stats']['sim_plant']
    assert plant.get('completed'), _explain(out)
    model, off, _ = offline_of(out['opts'], out['work'])
    data = load_run(out['bag'], model)
    n = min(len(off.q), len(data.q))
    assert n == len(off.q) == len(data.q) == 401
    assert float(np.max(np.abs(off.q[:n] - data.q[:n]))) == 0.0
    assert float(np.max(np.abs(off.tau[:n] - data.tau[:n]))) == 0.0
    counts = runner.check_counts(out['stats'], data.counts, 'lockstep')
    assert counts['all_recorded'], counts
    assert plant['safe_steps'] == 0 and plant['unpaired_commands'] == 0
    # UDP only: no node opened a shared-memory segment; and the link carried the run
    assert out['shm'] and not any(out['shm'].values()), out['shm']
    # each node said, in one line, that it is on the network: range, domain, its interfaces
    pair = two_hosts['pair']
    for name, (dev, addr) in {'sim_plant': (pair.plant_if, pair.plant_ip),
                              'computed_torque_controller': (pair.ctl_if, pair.ctl_ip)}.items():
        said = [ln for ln in out['logs'][name].splitlines() if 'network discovery allowed' in ln]
        assert len(said) == 1, out['logs'][name][:2000]
        assert f'range SUBNET, domain {two_hosts["domain"]},' in said[0] and f'{dev} {addr}' in said[0], said
    after = two_hosts['pair'].veth_counters()
    crossed = {d: after[d]['tx_packets'] - before[d]['tx_packets'] for d in after}
    assert all(v > 401 for v in crossed.values()), crossed
    assert two_hosts['sniffer'].total() == 0, two_hosts['sniffer'].samples
    print(f'\ntwo hosts, lockstep: {n} steps, max |dq| 0, max |dtau| 0 vs offline; '
          f'{plant.get("states")} states; veth packets sent {crossed}; '
          f'{plant["states"] / max(plant.get("stepping_wall_s") or 1e-9, 1e-9):.0f} steps/s')


def test_realtime_across_the_link(two_hosts):
    out = _run_split(two_hosts, 'realtime', 'realtime')
    assert all(c in runner.CLEAN_EXITS for c in out['codes'].values()), _explain(out)
    plant = out['stats']['sim_plant']
    assert plant.get('completed'), _explain(out)
    lat = plant['command_latency_us']
    on = plant['on_time_fraction']
    model, off, rate = offline_of(out['opts'], out['work'])
    data = load_run(out['bag'], model)
    counts = runner.check_counts(out['stats'], data.counts, 'realtime')
    assert counts['all_recorded'], counts
    ratio = (tracking_summary(data)['max_tip_error']
             / tracking_summary(sim_run_data(off, list(model.joint_names)))['max_tip_error'])
    assert not any(out['shm'].values()), out['shm']
    assert two_hosts['sniffer'].total() == 0, two_hosts['sniffer'].samples
    print(f'\ntwo hosts, realtime 200 Hz: latency p50 {lat["p50"] / 1e3:.2f} ms '
          f'p99 {lat["p99"] / 1e3:.2f} ms max {lat["max"] / 1e3:.2f} ms, on time {on * 100:.2f} %, '
          f'safe steps {plant["safe_steps"]}, '
          f'missed ticks {plant["missed_ticks"]}, tip error {ratio:.2f}x offline')
    # the loop closes across the link at 200 Hz: the median answer within its period, most states
    # answered on time. Loose on purpose: the loaded 2-core CI machine saw 85 % on time; timing
    # itself is measured by the bench (the numbers are in the output above)
    assert lat['p50'] < 5000, lat
    assert on > 0.5, on


def test_link_cut_safe_action_and_resume(two_hosts):
    pair = two_hosts['pair']
    # 12 s: the cut comes 2 s after the test sees the plant start, which beside two hogs may be seconds
    # late, and control must then have 2 s left after it resumed (L36: cut at step 859, resumed at
    # 1374 of an 8 s run's 1601, against the 1201 needed)
    cfg = long_config(two_hosts['work'], 12.0)
    timeline: dict[str, float] = {}

    def cut(procs: dict[str, subprocess.Popen[bytes]], work: Path) -> dict[str, float]:
        # each time taken just before its `ip` call (which may take tens of ms to start here)
        time.sleep(2.0)
        timeline['down_ns'] = time.time_ns()
        pair.set_link(False)
        time.sleep(2.0)
        timeline['up_ns'] = time.time_ns()
        pair.set_link(True)
        return timeline

    out = _run_split(two_hosts, 'cut', 'realtime', config=cfg, case='long', during=cut, timeout=60)
    assert all(c in runner.CLEAN_EXITS for c in out['codes'].values()), _explain(out)
    plant = out['stats']['sim_plant']
    assert plant.get('completed'), _explain(out)
    period_ns = int(1e9 / 200.0)
    # the plant braked within its command timeout, counted
    assert plant['safe_steps'] > 0 and plant['timeouts'] > 0, plant
    # the bag (controller side): intact, finalised; what it missed is one window of states
    from robot_control.bag import BagReader
    with BagReader(out['bag']) as reader:
        assert reader.indexed and reader.lost_messages == 0 and reader.unreadable_chunks == 0
    received = state_stamps(out['bag'])
    stamps = [st for st, _ in received]
    ks = sorted({(s - stamps[0]) // period_ns for s in stamps})
    planned = int(plant['steps_planned']) + 1
    missing = sorted(set(range(planned)) - set(ks))
    gaps = []
    for k in missing:
        if gaps and k == gaps[-1][1] + 1:
            gaps[-1][1] = k
        else:
            gaps.append([k, k])
    # control resumed: states after the cut are recorded up to the end, answered by the controller
    assert ks[-1] == planned - 1, (ks[-1], planned, gaps, {k: v for k, v in plant.items() if 'us' not in k})
    # wall time -> plant step: the recorder's reception time minus the stamp before the cut
    # (the plant's clock started at the handshake; this also takes the link's latency out)
    offset = float(np.median([lt - st for st, lt in received if lt < timeline['down_ns']]))
    k_down = (timeline['down_ns'] - offset - stamps[0]) / period_ns
    k_up = (timeline['up_ns'] - offset - stamps[0]) / period_ns
    off_beat = plant.get('off_beat_steps_at', [])
    runs: list[list[int]] = []
    for k in off_beat:
        if runs and k <= runs[-1][1] + 3:
            runs[-1][1] = k
        else:
            runs.append([k, k])
    cut_runs = [r for r in runs if r[1] >= k_down - 5 and r[0] <= k_up + 200]
    assert cut_runs, (runs, k_down, k_up)
    main = max(cut_runs, key=lambda r: r[1] - r[0])  # the outage: held, then safe, until on-time commands
    first_safe, resumed = main[0], main[1] + 1
    why = (runs, k_down, k_up, {k: v for k, v in plant.items() if 'us' not in k and 'at' not in k})
    assert main[1] >= k_up - 1, why  # the plant stayed in its safe action until the link was back
    # and control resumed: on-time commands for the last 2 s at least. How soon after the link is
    # back is bench_two_hosts.py's to measure (1.13 s once beside two CPU hogs, L14; the test held it
    # within 1 s in the runs before)
    assert resumed - k_up <= 400 and resumed <= planned - 400, why
    # within its command timeout (50 ms = 10 periods), give or take the 2-core machine's scheduling
    # and the mapping of the cut's wall instant to a step through the recorder's reception times,
    # which lag beside two CPU hogs (L26: 34 steps). bench_two_hosts.py measures the delay itself.
    assert first_safe - k_down <= 10 + 50, (first_safe, k_down)
    # what the bag misses: nothing of the cut. The plant's writer keeps 1000 states of history
    # (PUBLISHER_DEPTH, 5 s), more than the 2 s cut, and resends them once the link is back; the
    # bag misses only the states no one published (missed ticks)
    lost = plant['states'] - len(stamps)  # published by the plant, not in the bag
    assert lost == 0, (gaps, lost, k_down, k_up)
    assert sum(g[1] - g[0] + 1 for g in gaps) <= plant['missed_ticks'], (gaps, plant['missed_ticks'])
    assert first_safe >= k_down - 5, (first_safe, k_down)   # the safe action came with the cut, not before
    assert len(stamps) == len(set(stamps)), 'a state recorded twice'
    model = build_model(load_params(cfg))
    data = load_run(out['bag'], model)
    # otherwise intact: everything published on the controller's side is in its bag
    counts = runner.check_counts(out['stats'], data.counts, 'realtime')['topics']
    for topic in ('/effort_controller/commands', '/computed_torque_controller/tracking_error',
                  '/desired_trajectory'):
        assert counts[topic]['published'] == counts[topic]['recorded'], counts
    assert counts['/joint_states']['published'] - counts['/joint_states']['recorded'] == lost
    on = plant['on_time_fraction']
    assert two_hosts['sniffer'].total() == 0, two_hosts['sniffer'].samples
    print(f'\ntwo hosts, link cut in a {planned} state realtime run (5 ms steps): '
          f'link down at step {k_down:.0f}, up at {k_up:.0f}; '
          f'plant off beat (held or safe) over {cut_runs} -> off beat from '
          f'{first_safe - k_down:+.0f} steps after the `ip link set down` call, '
          f'commands on time again {resumed - k_up:+.0f} steps '
          f'after the link came back; other off-beat runs {[r for r in runs if r not in cut_runs]}; '
          f'safe steps {plant["safe_steps"]}, timeouts {plant["timeouts"]}, late {plant["late_commands"]}, '
          f'unpaired {plant["unpaired_commands"]}, feed holds {plant["feed_holds"]}, saturated steps '
          f'{plant["saturated_steps"]}; bag misses states {gaps} ({lost} of {plant["states"]} published; '
          f'missed ticks {plant["missed_ticks"]}), '
          f'{len(data.t)} tracking rows; on time {on * 100:.2f} %; published/recorded '
          f'{ {t: (c["published"], c["recorded"]) for t, c in counts.items()} }')

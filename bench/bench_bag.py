"""Bag read throughput: the report's loading path against the raw MCAP reader.

    python bench/bench_bag.py [--messages 100000] [--repeat 5] [--json] [--profile] [--keep DIR]

Writes a bag of ``--messages`` messages with :class:`robot_control.bag.BagWriter`, then times
the raw ``mcap`` reader (the baseline), ``BagReader.messages()`` and
``robot_control.results.analysis.load_run`` on it. Target: load_run >= 50 % of the baseline;
exit code 0 on PASS, 1 on FAIL. What is written and timed: ``--help`` (``_EPILOG``); results
in docs/benchmarks.md.
"""
from __future__ import annotations

import argparse
import cProfile
import io
import json
import pstats
import shutil
import struct
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

try:
    from robot_control.bag import BagReader, BagWriter, QosProfile
except ImportError:  # run as a script from a source checkout: bench/ is sys.path[0]
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    from robot_control.bag import BagReader, BagWriter, QosProfile

STATE = '/joint_states'
COMMAND = '/effort_controller/commands'
ERROR = '/computed_torque_controller/tracking_error'
TARGET = 0.5
PERIOD_NS = 5_000_000


def write_bag(path: Path, n_messages: int) -> dict[str, Any]:
    """A stack-like bag of ``n_messages`` messages; returns what was written."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    joints = ['joint1', 'joint2']
    steps = -(-n_messages // 3)
    t0 = time.time_ns()
    written = 0
    with BagWriter(path, max_chunk_age_s=None) as bag:
        bag.add_topic(STATE, 'sensor_msgs/msg/JointState', QosProfile(history='unknown', depth=0))
        bag.add_topic(COMMAND, 'std_msgs/msg/Float64MultiArray', QosProfile(history='unknown', depth=0))
        bag.add_topic(ERROR, 'sensor_msgs/msg/JointState', QosProfile(history='unknown', depth=0))
        for k in range(steps):
            stamp = k * PERIOD_NS
            q = [0.3 + 1e-4 * k, 1.2 - 1e-4 * k]
            qd = [0.01 * (k % 50), -0.02]
            tau = [150.0 + 0.01 * k, 60.0 - 0.01 * k]
            log = t0 + k * PERIOD_NS
            state = JointState()
            state.header.stamp.sec, state.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
            state.name = joints
            state.position, state.velocity, state.effort = q, qd, tau
            out = [(STATE, serialize_message(state), log)]
            if written + 2 <= n_messages:
                out.append((COMMAND, serialize_message(Float64MultiArray(data=tau)), log + 900_000))
                err = JointState()
                err.header.stamp = state.header.stamp
                err.name = joints
                err.position, err.velocity, err.effort = [1e-5, -2e-5], [1e-4, 3e-4], tau
                out.append((ERROR, serialize_message(err), log + 950_000))
            for topic, data, t in out[:n_messages - written]:
                bag.write(topic, data, t)
                written += 1
            if written >= n_messages:
                break
    mcap = next(path.glob('*.mcap'))
    return {'messages': written, 'steps': steps, 'mcap': str(mcap), 'mcap_bytes': mcap.stat().st_size}


def read_mcap_raw(mcap: Path) -> int:
    from mcap.reader import make_reader
    n = 0
    with open(mcap, 'rb') as f:
        for _schema, _channel, _message in make_reader(f).iter_messages():
            n += 1
    return n


def read_bag_reader(bag: Path) -> int:
    n = 0
    with BagReader(bag) as reader:
        for _ in reader.messages():
            n += 1
    return n


def read_load_run(bag: Path) -> int:
    from robot_control.results.analysis import load_run
    data = load_run(bag)
    return sum(data.counts.values())


# -- proposal: decode only the fields load_run uses, straight from the CDR layout ---------------

class _Stamp:
    __slots__ = ('sec', 'nanosec')

    def __init__(self, sec: int, nanosec: int) -> None:
        self.sec, self.nanosec = sec, nanosec


class _Header:
    __slots__ = ('stamp',)

    def __init__(self, stamp: _Stamp) -> None:
        self.stamp = stamp


class _JointState:
    __slots__ = ('header', 'name', 'position', 'velocity', 'effort')


class _Float64MultiArray:
    __slots__ = ('data',)


_U32 = struct.Struct('<I').unpack_from
_STAMP = struct.Struct('<iI').unpack_from


def _f64_seq(d: bytes, o: int) -> tuple[tuple[float, ...], int]:
    """A float64 sequence at offset o (4-byte aligned); CDR aligns from the payload (byte 4)."""
    o = (o + 3) & ~3
    (n,) = _U32(d, o)
    o += 4
    if n == 0:
        return (), o
    o = 4 + ((o - 4 + 7) & ~7)
    return struct.unpack_from(f'<{n}d', d, o), o + 8 * n


def decode_joint_state(d: bytes) -> _JointState:
    """sensor_msgs/msg/JointState from little-endian CDR (encapsulation header 00 01)."""
    m = _JointState()
    sec, nsec = _STAMP(d, 4)
    m.header = _Header(_Stamp(sec, nsec))
    (n,) = _U32(d, 12)
    o = 16 + n                                  # frame_id: length, bytes (with its NUL)
    o = (o + 3) & ~3
    (count,) = _U32(d, o)
    o += 4
    names = []
    for _ in range(count):
        o = (o + 3) & ~3
        (n,) = _U32(d, o)
        names.append(d[o + 4:o + 3 + n].decode())
        o += 4 + n
    m.name = names
    m.position, o = _f64_seq(d, o)
    m.velocity, o = _f64_seq(d, o)
    m.effort, o = _f64_seq(d, o)
    if o > len(d):
        raise ValueError('JointState CDR shorter than its sequences')
    return m


def decode_float64_multi_array(d: bytes) -> _Float64MultiArray:
    """std_msgs/msg/Float64MultiArray from little-endian CDR."""
    (dims,) = _U32(d, 4)
    o = 8
    for _ in range(dims):                       # MultiArrayDimension: label, size, stride
        (n,) = _U32(d, o)
        o = ((o + 4 + n + 3) & ~3) + 8
    o += 4                                      # data_offset
    m = _Float64MultiArray()
    m.data, o = _f64_seq(d, o)
    if o > len(d):
        raise ValueError('Float64MultiArray CDR shorter than its data')
    return m


class FastFieldStore:
    """Stands in for the rosbags type store in load_run: the two hot types decoded by layout,
    anything else (or big-endian CDR) by rosbags."""

    _FAST = {'sensor_msgs/msg/JointState': decode_joint_state,
             'std_msgs/msg/Float64MultiArray': decode_float64_multi_array}

    def __init__(self, fallback: Any) -> None:
        self.fallback = fallback

    def deserialize_cdr(self, data: bytes, type_name: str) -> Any:
        fast = self._FAST.get(type_name)
        if fast is not None and data[1] == 1:
            return fast(data)
        return self.fallback.deserialize_cdr(data, type_name)


def read_load_run_fast_fields(bag: Path) -> int:
    """load_run with FastFieldStore patched in (this process only): the proposed patch."""
    from robot_control.results import analysis
    original = analysis._typestore
    store = FastFieldStore(original())
    analysis._typestore = lambda: store
    try:
        data = analysis.load_run(bag)
    finally:
        analysis._typestore = original
    return sum(data.counts.values())


def check_fast_fields_match(bag: Path) -> None:
    """The proposal gives load_run the very same arrays."""
    import numpy as np

    from robot_control.results import analysis
    ref = analysis.load_run(bag)
    original = analysis._typestore
    analysis._typestore = lambda: FastFieldStore(original())
    try:
        fast = analysis.load_run(bag)
    finally:
        analysis._typestore = original
    for name in ('t', 'q', 'qd', 'q_d', 'tau', 'state_log_ns', 'command_log_ns', 'state_stamp_ns'):
        if not np.array_equal(getattr(ref, name), getattr(fast, name)):
            raise SystemExit(f'bench_bag: the field decoder changes load_run\'s {name}')
    if ref.joints != fast.joints or ref.counts != fast.counts:
        raise SystemExit('bench_bag: the field decoder changes load_run\'s joints or counts')


def best_times(fns: dict[str, Callable[[], int]], repeat: int) -> dict[str, tuple[float, int]]:
    """Best wall time of each, the runs interleaved (a load change on this shared machine then
    hits every candidate alike)."""
    best: dict[str, tuple[float, int]] = {name: (float('inf'), -1) for name in fns}
    for _ in range(repeat):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            count = fn()
            best[name] = (min(best[name][0], time.perf_counter() - t0), count)
    return best


def profile_load_run(bag: Path, top: int = 18) -> str:
    from robot_control.results.analysis import load_run
    prof = cProfile.Profile()
    prof.enable()
    load_run(bag)
    prof.disable()
    out = io.StringIO()
    stats = pstats.Stats(prof, stream=out)
    stats.sort_stats('tottime').print_stats(top)
    return out.getvalue()


def run(n_messages: int, repeat: int, keep: Path | None, profile: bool) -> dict[str, Any]:
    work = Path(tempfile.mkdtemp(prefix='bench_bag_'))
    bag = (keep if keep is not None else work / 'bench')
    if bag.exists():
        raise SystemExit(f'bench_bag: {bag} already exists')
    try:
        t0 = time.perf_counter()
        info = write_bag(bag, n_messages)
        info['write_s'] = time.perf_counter() - t0
        mcap = Path(info['mcap'])
        read_load_run(bag)  # warm imports (rosbags type store) and the page cache
        check_fast_fields_match(bag)
        results: dict[str, Any] = {}
        timed = best_times({'mcap_raw': lambda: read_mcap_raw(mcap),
                            'bag_reader': lambda: read_bag_reader(bag),
                            'load_run': lambda: read_load_run(bag),
                            'load_run_fast_fields': lambda: read_load_run_fast_fields(bag)}, repeat)
        for name, (seconds, count) in timed.items():
            if count != info['messages']:
                raise SystemExit(f'bench_bag: {name} read {count} messages, {info["messages"]} were written')
            results[name] = {'seconds': seconds, 'messages_per_s': count / seconds}
        base = results['mcap_raw']['messages_per_s']
        for r in results.values():
            r['ratio_to_raw'] = r['messages_per_s'] / base
        ratio = results['load_run']['ratio_to_raw']
        out: dict[str, Any] = {'bag': info, 'repeat': repeat, 'results': results, 'target_ratio': TARGET,
                               'pass': ratio >= TARGET}
        if profile:
            out['load_run_profile'] = profile_load_run(bag)
        return out
    finally:
        shutil.rmtree(work, ignore_errors=True)


def format_result(r: dict[str, Any]) -> str:
    b = r['bag']
    lines = [f"bag: {b['messages']} messages, {b['mcap_bytes'] / 2**20:.1f} MiB mcap (zstd), "
             f"written in {b['write_s']:.1f} s; best of {r['repeat']}"]
    labels = {'mcap_raw': 'mcap raw iter_messages (baseline)', 'bag_reader': 'BagReader.messages()',
              'load_run': 'analysis.load_run (report path)',
              'load_run_fast_fields': 'load_run + field decoder (proposal)'}
    for name, res in r['results'].items():
        lines.append(f"  {labels[name]:<36} {res['messages_per_s']:>12,.0f} msg/s  {res['seconds']:7.3f} s  "
                     f"{res['ratio_to_raw'] * 100:6.1f} % of raw")
    ratio = r['results']['load_run']['ratio_to_raw']
    lines.append(f"{'PASS' if r['pass'] else 'FAIL'}: load_run at {ratio * 100:.1f} % of raw read speed "
                 f"(target >= {r['target_ratio'] * 100:.0f} %); the proposal is not the report path and "
                 "does not count")
    if 'load_run_profile' in r:
        lines.append(r['load_run_profile'])
    return '\n'.join(lines)


#: The details of the module docstring, shown by --help.
_EPILOG = """\
Writes a bag of ``--messages`` messages (default 100k) with :class:`robot_control.bag.BagWriter`
(its defaults: zstd chunks of 64 KiB), one third each on ``/joint_states`` (2-joint JointState:
names, position, velocity, effort), ``/effort_controller/commands`` (Float64MultiArray, 2 values)
and ``/computed_torque_controller/tracking_error`` (JointState, stamped like its state), at
200 Hz, CDR from ``rclpy.serialization`` (no DDS, no ``rclpy.init``).  Then it times, in the same
process and on the same file (best of ``--repeat`` interleaved runs, page cache warm):

1. baseline: ``mcap.reader.make_reader(f).iter_messages()`` (log-time order, decompression, no
   decoding), the raw read speed of the file;
2. ``BagReader.messages()``: our crash-tolerant reader (same work, plus BagMessage tuples);
3. ``robot_control.results.analysis.load_run``: what ``robot-control report`` does per bag (read +
   CDR decode of every message + arrays).

and prints messages/s with the ratio to the baseline.  A fourth row measures a *proposal*,
not the report path: load_run with JointState and Float64MultiArray decoded field by field
from the CDR layout (``struct``) instead of by rosbags' ``deserialize_cdr``, checked to give
load_run exactly the same arrays.  Target: load_run >= 50 % of the baseline;
PASS/FAIL is printed as measured.  ``--profile`` adds a cProfile of one load_run (where the time
goes).  Exit code 0 on PASS, 1 on FAIL.
"""


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0], epilog=_EPILOG,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--messages', type=int, default=100_000)
    p.add_argument('--repeat', type=int, default=5)
    p.add_argument('--json', action='store_true')
    p.add_argument('--profile', action='store_true', help='cProfile one load_run')
    p.add_argument('--keep', type=Path, default=None, help='write the bag here and keep it')
    a = p.parse_args(argv)
    if a.messages < 3 or a.repeat < 1:
        p.error('--messages must be >= 3 and --repeat >= 1')
    result = run(a.messages, a.repeat, a.keep, a.profile)
    print(json.dumps(result, indent=1) if a.json else format_result(result))
    return 0 if result['pass'] else 1


if __name__ == '__main__':
    raise SystemExit(main())

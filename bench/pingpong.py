"""Bare rclpy ping-pong between two processes: the transport baseline for other benchmarks.

    python bench/pingpong.py --seconds 5 [--json] [--no-profile] [--domain N]
    python bench/pingpong.py --discovery-trials 20 [--json] [--no-profile]

Closed loop over std_msgs/Float64MultiArray on ``pingpong/ping`` and ``pingpong/pong``, one
ping in flight. ``measure_pingpong(seconds, env)`` runs the ping side in a fresh process on
purpose: DDS settings are read when a process creates its first participant, so an
in-process ping could not honour ``env``. The message, QoS, process layout and discovery
numbers: ``--help`` (``_EPILOG``); results in docs/benchmarks.md.
"""
from __future__ import annotations

import argparse
import json
import os
import queue
import signal
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

try:
    from robot_control.ros import env as ros_env
except ImportError:  # run as a script from a source checkout: bench/ is sys.path[0]
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    from robot_control.ros import env as ros_env

PING_TOPIC = 'pingpong/ping'
PONG_TOPIC = 'pingpong/pong'
STARTUP_TIMEOUT_S = 30.0
_SCRIPT = str(Path(__file__).resolve())


# ---------------------------------------------------------------------------------------------
# Orchestration (no rclpy here)
# ---------------------------------------------------------------------------------------------

def _kill(proc: subprocess.Popen | None, grace: float = 3.0) -> None:
    if proc is None or proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(timeout=grace)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=grace)


def measure_pingpong(seconds: float, env: dict[str, str] | None = None,
                     echo_delay: float = 0.0, priority: int = 0) -> dict[str, Any]:
    """Run a ping-pong for ``seconds`` (0: discovery only) and return the results.

    ``env`` is the complete environment of both processes; by default a fresh private domain is
    allocated and ``ros_env.ros_environment`` is used.  It must be loopback-only
    (``ros_env.require_loopback``).  Keys of the result: round_trips, seconds, rate_hz,
    rtt_us {mean, p50, p90, p99, max}, discovery {echo_startup_s, match_s, first_pong_s,
    total_s}, domain_id, profile (the FASTRTPS_DEFAULT_PROFILES_FILE used, or None).
    ``priority`` > 0 runs both processes at that SCHED_FIFO priority (``chrt -f``; the echo
    process inherits it), as the runner's loop nodes run with ``--realtime-priority``.
    Raises RuntimeError with the child's stderr tail on failure or timeout.
    """
    domain_id = None
    if env is None:
        domain_id = ros_env.allocate_domain_id()
        env = ros_env.ros_environment(domain_id)
    try:
        ros_env.require_loopback(env)
        cmd = [sys.executable, _SCRIPT, '--ping', '--seconds', str(float(seconds)),
               '--echo-delay', str(float(echo_delay))]
        if priority:
            cmd = ['chrt', '-f', str(int(priority))] + cmd
        proc = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        try:
            out, err = proc.communicate(timeout=seconds + echo_delay + 2 * STARTUP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            _kill(proc)
            out, err = proc.communicate()
            raise RuntimeError(f'ping-pong did not finish in time; stderr: {err[-2000:]}') from None
        finally:
            _kill(proc)
        result = None
        for line in reversed(out.splitlines()):
            if line.startswith('{'):
                result = json.loads(line)
                break
        if proc.returncode != 0 or result is None or 'error' in result:
            why = result.get('error') if result else f'exit code {proc.returncode}'
            raise RuntimeError(f'ping-pong failed: {why}; stderr: {err[-2000:]}')
        return result
    finally:
        if domain_id is not None:
            ros_env.release_domain_id(domain_id)


def _summary(values: list[float]) -> dict[str, float]:
    s = sorted(values)
    return {'n': len(s), 'min': s[0], 'median': statistics.median(s),
            'p90': _percentile(s, 90), 'max': s[-1], 'mean': statistics.fmean(s)}


def measure_discovery(trials: int, env: dict[str, str] | None = None,
                      echo_delay: float = 0.0) -> dict[str, Any]:
    """``trials`` fresh ping/echo process pairs; distributions of the discovery times."""
    runs = [measure_pingpong(0.0, env, echo_delay)['discovery'] for _ in range(trials)]
    keys = ('echo_startup_s', 'match_s', 'first_pong_s', 'total_s')
    return {'trials': trials, 'echo_delay': echo_delay,
            'profile': (env or {}).get('FASTRTPS_DEFAULT_PROFILES_FILE'),
            **{k: _summary([r[k] for r in runs]) for k in keys}, 'runs': runs}


def _percentile(sorted_values: list[float], pct: float) -> float:
    if not sorted_values:
        return float('nan')
    k = max(0, min(len(sorted_values) - 1, int(round(pct / 100 * len(sorted_values) + 0.5)) - 1))
    return sorted_values[k]


# ---------------------------------------------------------------------------------------------
# DDS sides (rclpy imported lazily, only in the --ping / --echo processes)
# ---------------------------------------------------------------------------------------------

def _qos():
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def _parent_watch(stop: threading.Event) -> None:
    """Set ``stop`` when the parent process goes away (we get re-parented)."""
    parent = os.getppid()

    def watch() -> None:
        while not stop.wait(0.2):
            if os.getppid() != parent:
                stop.set()
    threading.Thread(target=watch, daemon=True, name='parent-watch').start()


def run_echo(timeout: float) -> int:
    """Echo every ping back as a pong until ``timeout``, SIGTERM/SIGINT, or parent exit."""
    ros_env.require_loopback()
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from std_msgs.msg import Float64MultiArray

    stop = threading.Event()
    _parent_watch(stop)
    rclpy.init()
    node = rclpy.create_node('pingpong_echo')
    t_node = time.monotonic()  # the DDS participant exists from here on
    try:
        pub = node.create_publisher(Float64MultiArray, PONG_TOPIC, _qos())
        node.create_subscription(Float64MultiArray, PING_TOPIC, pub.publish, _qos())
        print(f'READY {t_node:.6f} {time.monotonic():.6f}', flush=True)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        deadline = time.monotonic() + timeout
        while not stop.is_set() and rclpy.ok() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _read_lines(stream, out: queue.Queue) -> None:
    for line in stream:
        out.put(line)
    out.put(None)


def run_ping(seconds: float, echo_delay: float = 0.0) -> dict[str, Any]:
    """The measuring side; returns the result dict (with 'error' on failure).

    ``echo_delay``: seconds to wait between creating this node and starting the echo process
    (to measure discovery once this participant's initial announcements are over).
    """
    ros_env.require_loopback()
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Float64MultiArray

    rclpy.init()
    node = rclpy.create_node('pingpong_ping')
    echo = None
    result: dict[str, Any] = {'domain_id': int(os.environ['ROS_DOMAIN_ID']),
                              'profile': os.environ.get('FASTRTPS_DEFAULT_PROFILES_FILE')}
    try:
        state = {'seq': 0, 't_sent': 0, 'first_pong': None}
        rtts_ns: list[int] = []
        msg = Float64MultiArray()
        msg.data = [0.0, 0.0]
        pub = node.create_publisher(Float64MultiArray, PING_TOPIC, _qos())
        measuring = threading.Event()

        def send() -> None:
            state['seq'] += 1
            msg.data[0] = float(state['seq'])
            state['t_sent'] = time.perf_counter_ns()
            pub.publish(msg)

        def on_pong(pong: Float64MultiArray) -> None:
            now = time.perf_counter_ns()
            if int(pong.data[0]) != state['seq']:
                return  # stale probe
            if state['first_pong'] is None:
                state['first_pong'] = time.monotonic()
            if measuring.is_set():
                rtts_ns.append(now - state['t_sent'])
                send()

        node.create_subscription(Float64MultiArray, PONG_TOPIC, on_pong, _qos())
        executor = SingleThreadedExecutor()
        executor.add_node(node)

        if echo_delay > 0:
            executor.spin_once(timeout_sec=0.0)
            time.sleep(echo_delay)
        t_spawn = time.monotonic()
        echo = subprocess.Popen(
            [sys.executable, _SCRIPT, '--echo', '--timeout', str(seconds + 2 * STARTUP_TIMEOUT_S)],
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, text=True)
        lines: queue.Queue = queue.Queue()
        threading.Thread(target=_read_lines, args=(echo.stdout, lines), daemon=True).start()
        deadline = t_spawn + STARTUP_TIMEOUT_S
        t_ready = t_match = None
        t_probe = 0.0
        while state['first_pong'] is None:
            now = time.monotonic()
            if now > deadline:
                raise TimeoutError(f'no pong within {STARTUP_TIMEOUT_S:.0f} s of starting echo '
                                   f'(echo ready: {t_ready is not None}, matched: {t_match is not None})')
            if echo.poll() is not None:
                raise RuntimeError(f'echo exited early with code {echo.returncode}')
            if t_ready is None:
                try:
                    line = lines.get_nowait()
                except queue.Empty:
                    line = ''
                if line and line.startswith('READY '):
                    t_node, t_ready = (float(x) for x in line.split()[1:3])
            if t_match is None and pub.get_subscription_count() > 0:
                t_match = time.monotonic()
            if t_match is not None and now - t_probe > 0.05:  # volatile: probe until answered
                t_probe = now
                send()
            executor.spin_once(timeout_sec=0.002)
        if t_ready is None:  # READY is printed before the echo spins, so it is there by now
            line = lines.get(timeout=5.0)
            t_node, t_ready = (float(x) for x in line.split()[1:3])
        result['discovery'] = {
            'echo_startup_s': t_node - t_spawn,
            'match_s': t_match - t_node,
            'first_pong_s': state['first_pong'] - t_node,
            'total_s': state['first_pong'] - t_spawn,
        }

        if seconds > 0:
            measuring.set()
            t0 = time.perf_counter()
            end = t0 + seconds
            last_count, last_progress = 0, t0
            send()
            while (now := time.perf_counter()) < end:
                executor.spin_once(timeout_sec=0.05)
                if len(rtts_ns) != last_count:
                    last_count, last_progress = len(rtts_ns), now
                elif now - last_progress > 1.0:  # reliable QoS should never lose one; be safe
                    last_progress = now
                    send()
            elapsed = time.perf_counter() - t0
            measuring.clear()
            rtts = sorted(r / 1000.0 for r in rtts_ns)
            result.update({
                'round_trips': len(rtts), 'seconds': elapsed, 'rate_hz': len(rtts) / elapsed,
                'rtt_us': {'mean': statistics.fmean(rtts) if rtts else float('nan'),
                           'p50': _percentile(rtts, 50), 'p90': _percentile(rtts, 90),
                           'p99': _percentile(rtts, 99), 'max': rtts[-1] if rtts else float('nan')},
            })
        return result
    except Exception as exc:  # reported to the orchestrator as JSON, not a traceback
        result['error'] = f'{type(exc).__name__}: {exc}'
        return result
    finally:
        _kill(echo)
        node.destroy_node()
        rclpy.try_shutdown()


# ---------------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------------

def _format(result: dict[str, Any]) -> str:
    d = result['discovery']
    lines = [f"domain {result['domain_id']}, profile: {result.get('profile') or 'none'}",
             f"discovery: echo start-up {d['echo_startup_s'] * 1e3:.0f} ms, match "
             f"{d['match_s'] * 1e3:.0f} ms, first pong {d['first_pong_s'] * 1e3:.0f} ms"]
    if 'rtt_us' in result:
        r = result['rtt_us']
        lines.append(f"{result['round_trips']} round trips in {result['seconds']:.2f} s: "
                     f"{result['rate_hz']:.0f} round trips/s, RTT p50 {r['p50']:.0f} us, "
                     f"p99 {r['p99']:.0f} us, max {r['max']:.0f} us")
    return '\n'.join(lines)


def _format_discovery(res: dict[str, Any]) -> str:
    out = [f"{res['trials']} trials, echo started {res['echo_delay']:g} s after ping, "
           f"profile: {res['profile'] or 'none'}"]
    for k in ('echo_startup_s', 'match_s', 'first_pong_s', 'total_s'):
        s = res[k]
        out.append(f"{k:15s} median {s['median'] * 1e3:7.0f} ms  p90 {s['p90'] * 1e3:7.0f} ms  "
                   f"max {s['max'] * 1e3:7.0f} ms  min {s['min'] * 1e3:7.0f} ms")
    return '\n'.join(out)


#: The details of the module docstring, shown by --help.
_EPILOG = """\
Message: std_msgs/Float64MultiArray with 2 doubles [seq, 0]; QoS reliable, keep_last depth 10,
volatile, on topics ``pingpong/ping`` and ``pingpong/pong``.  Closed loop: one ping in flight;
the next one is sent from the pong callback.  SingleThreadedExecutor on both sides.

Process layout (every process gets its environment from ``robot_control.ros.env``):

* ``measure_pingpong(seconds, env)`` (importable, no rclpy import in the caller) starts the
  *ping* side, ``python bench/pingpong.py --ping``, with exactly ``env``, and parses its JSON.
  Running ping in a fresh process is deliberate: the DDS settings (domain, profile) are read
  when a process creates its first participant, so an in-process ping could not honour ``env``.
* the ping side creates its node, starts the *echo* side ``python bench/pingpong.py --echo`` as
  a subprocess (same env), waits until its publisher is matched and a first pong came back,
  then measures for ``seconds``.
* everything is bounded: the ping side gives up after a startup timeout, the echo side exits
  after ``--timeout`` or as soon as its parent is gone, and every parent kills its child in a
  ``finally``.

Discovery numbers reported with each run (time.monotonic is system-wide on Linux, so the echo
side's timestamps are comparable):  ``echo_startup_s`` spawn -> echo node (DDS participant)
created, i.e. Python + rclpy start-up; ``match_s`` echo node created -> the ping publisher sees
the echo subscription matched; ``first_pong_s`` echo node created -> first pong received (both
directions matched; volatile QoS, so pings are re-sent every 50 ms until one is answered);
``total_s`` spawn -> first pong.
"""


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0], epilog=_EPILOG,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--seconds', type=float, default=5.0, help='measurement time (default 5)')
    p.add_argument('--json', action='store_true', help='print the result as one JSON line')
    p.add_argument('--domain', type=int, help='ROS domain id (default: a freshly allocated one)')
    p.add_argument('--no-profile', action='store_true',
                   help='run without config/fastdds_profile.xml (for comparison)')
    p.add_argument('--discovery-trials', type=int, metavar='N',
                   help='measure discovery only, over N fresh process pairs')
    p.add_argument('--echo-delay', type=float, default=0.0, metavar='S',
                   help='start the echo process S seconds after the ping node (default 0)')
    p.add_argument('--echo', action='store_true', help=argparse.SUPPRESS)
    p.add_argument('--ping', action='store_true', help=argparse.SUPPRESS)
    p.add_argument('--timeout', type=float, default=120.0, help=argparse.SUPPRESS)
    args = p.parse_args(argv)

    try:
        if args.echo:
            return run_echo(args.timeout)
        if args.ping:
            result = run_ping(args.seconds, args.echo_delay)
            print(json.dumps(result), flush=True)
            return 1 if 'error' in result else 0
    except RuntimeError as exc:  # require_loopback
        print(f'pingpong: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:  # SIGTERM/SIGINT, possibly while rclpy is still importing
        return 130

    domain_id = args.domain if args.domain is not None else ros_env.allocate_domain_id()
    try:
        env = ros_env.ros_environment(domain_id)
        if args.no_profile:
            env.pop('FASTRTPS_DEFAULT_PROFILES_FILE', None)
            env.pop('FASTDDS_DEFAULT_PROFILES_FILE', None)
        if args.discovery_trials:
            res = measure_discovery(args.discovery_trials, env, args.echo_delay)
            print(json.dumps(res) if args.json else _format_discovery(res))
        else:
            res = measure_pingpong(args.seconds, env, args.echo_delay)
            print(json.dumps(res) if args.json else _format(res))
        return 0
    except (RuntimeError, ValueError) as exc:
        print(f'pingpong: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    finally:
        if args.domain is None:
            ros_env.release_domain_id(domain_id)


if __name__ == '__main__':
    signal.signal(signal.SIGTERM, signal.default_int_handler)  # orchestrator: clean up children
    sys.exit(main())

"""`robot-control run`: the four nodes as separate processes, no launch file.

Starts bag_recorder, computed_torque_controller, trajectory_publisher and sim_plant on a
private loopback-only domain, lets the plant run the case, stops the others with SIGINT
(recorder last, so it finalizes the bag), then checks that the bag holds every message
each node says it published, and summarizes tracking, timing and health.

A degraded run (see `health`) makes the CLI exit 3 unless `--allow-degraded`. Realtime runs
put the plant and the controller at SCHED_FIFO priority 50 with memory locked, where that is
permitted. The nodes run in their own session, so a Ctrl-C reaches the runner, which stops
them in order and finalises the bag. See docs/health.md (run health, how a run ends) and
docs/timing.md (real-time priority).
"""
from __future__ import annotations

import copy
import dataclasses
import json
import logging
import os
import pickle
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from robot_control.bag import BagError, BagLock
from robot_control.core.laws import SERVO_LAWS
from robot_control.core.simulate import period_ns, simulate
from robot_control.core.validation import ConfigError
from robot_control.launch import NODES, forkserver
from robot_control.launch.forkserver import ForkedProcess
from robot_control.params.config import (
    build_law,
    build_model,
    build_servo,
    build_trajectory,
    case_duration,
    check_law_mode,
    check_sampled_stability,
    encoder_noise,
    estimate_model,
    load_params,
    merge_params,
    param,
    plant_mode,
    resolve_params_file,
)
from robot_control.params.schema import check_params_file, read_checked
from robot_control.params.schema import value as schema_value
from robot_control.results.analysis import (
    excluded_text,
    load_run,
    sim_run_data,
    timing_summary,
    tracking_summary,
)
from robot_control.ros import env as ros_env

#: A node process: exec'd (Popen) or forked from the fork server (ForkedProcess).
Process = subprocess.Popen[bytes] | ForkedProcess


class RunError(RuntimeError):
    """The run could not complete; the text says which node and why."""


@dataclass
class RunOptions:
    config: Path
    law: str | None = None
    case: str | None = None
    mode: str = 'lockstep'
    bag: Path | None = None
    mass_error: float | None = None
    com_error: float | None = None
    error_sign: float | None = None
    model_file: Path | None = None           # controller.model_file: an identified model
    command_timeout: float | None = None
    compare_offline: bool = True
    domain_id: int | None = None
    realtime_priority: int | None = None   # None: 50 for the plant and controller in realtime, 0 in lockstep
    rate_hz: float | None = None
    namespace: str | None = None           # e.g. 'arm1': every node in /arm1, topics and /clock with it
    remaps: tuple[str, ...] = ()           # 'from:=to', passed to every node as -r
    on_start: Any = None                   # called with the domain id once it is chosen
    allow_network: bool = False            # keep the user's discovery range / static peers, accept domain 0


#: Health thresholds. A run is degraded when the plant took a safe step or got an unpaired
#: command, when a saturation happened that the offline simulation of the same case does not
#: have, or in realtime when fewer than MIN_ON_TIME of commands were on time, more than
#: MAX_MISSED_FRACTION of the periods were missed ticks, or tracking is worse than
#: MAX_TRACKING_RATIO x offline and above RATIO_FLOOR (docs/health.md).
MIN_ON_TIME = 0.999
MAX_TRACKING_RATIO = 1.2
#: The tracking ratio to offline is judged only above this absolute error (m at the tip, else
#: rad): 10 um, a 40th of the lecture's computed-torque error; below it a ratio is sampling noise.
RATIO_FLOOR = 1.0e-5
#: Missed ticks degrade a realtime run above this fraction of its periods, the on-time budget:
#: one late wake-up holds the last command one period (1.07x nominal torque, bench_hold.py).
MAX_MISSED_FRACTION = 1.0 - MIN_ON_TIME
#: The nodes on the control loop, which get real-time priority.
LOOP_NODES = ('sim_plant', 'computed_torque_controller')
#: The other two run real-time too, this much lower: at normal priority a busy process can preempt them
#: while they hold a lock that the loop nodes' DDS needs (measured: plant ticks up to 7.7 ms late under two
#: CPU hogs, against 0.8 ms with them real-time); below the loop, so their start-up bursts cannot delay it.
HELPER_PRIORITY_OFFSET = 20


class RunInterrupted(RuntimeError):
    """The run was stopped before the plant finished; the text says what happened to the bag."""


def _params(opts: RunOptions, params: Mapping[str, Any] | None) -> Mapping[str, Any]:
    """The run's params file (merged `/**`), as run() read and checked it once; read here when not given."""
    return load_params(opts.config) if params is None else params


def run_plant_mode(opts: RunOptions, params: Mapping[str, Any] | None = None) -> str:
    """The plant mode of a run: servo for the servo_* laws (their commands are the servo's
    position references), else the params file's plant.mode (effort by default)."""
    params = _params(opts, params)
    law = opts.law or param(params, 'controller.law', '', str)
    return 'servo' if law in SERVO_LAWS else plant_mode(params)


def command_topic(opts: RunOptions, params: Mapping[str, Any] | None = None) -> str:
    """The run's command topic (relative): efforts, or the servo's position references."""
    from robot_control.ros.names import command_name  # no rclpy at import time in the core
    return command_name(run_plant_mode(opts, params))


def stack_overrides(opts: RunOptions, duration: float, stats: Path, bag: Path,
                    params: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The parameter overrides the runner gives the nodes (a params-file document, node keys
    ``/**/<name>``): the run's options, the start barrier's waits, stats files in ``stats``,
    the recorder's ``bag``. Written to a file, it goes after the params file on every node."""
    common: dict[str, Any] = {'case': opts.case or ''}
    params = _params(opts, params)
    mode = run_plant_mode(opts, params)
    common['plant'] = {'mode': mode}   # every node: the controller checks its law against it
    if opts.rate_hz is not None:
        common['plant']['rate_hz'] = float(opts.rate_hz)
    ctl: dict[str, Any] = {}
    if opts.law:
        ctl['law'] = opts.law
    err = {k: v for k, v in (('mass', opts.mass_error), ('com', opts.com_error), ('sign', opts.error_sign))
           if v is not None}
    if err:
        ctl['model_error'] = {k: float(v) for k, v in err.items()}
    if opts.model_file is not None:
        ctl['model_file'] = str(Path(opts.model_file).resolve())
    if ctl:
        common['controller'] = ctl
    lockstep = opts.mode == 'lockstep'
    timeout = opts.command_timeout if opts.command_timeout is not None else (2.0 if lockstep else 0.05)
    # realtime starts with the same handshake as lockstep (the command for state 0), so both
    # run the same steps as the offline simulation
    plant = {'timing': opts.mode, 'duration': duration, 'command_timeout': float(timeout)}
    # relative: the recorder resolves them in its namespace, so it records its own stack's topics
    topics = ['joint_states', command_topic(opts, params), 'desired_trajectory', 'tracking_error',
              'feed_hold', 'diagnostics', '/parameter_events', 'robot_description'] + (
                  ['/clock'] if lockstep else [])
    if (opts.law or param(params, 'controller.law', '', str)) == 'adaptive_computed_torque':
        topics.append('parameter_estimate')
    ns = namespace_prefix(opts.namespace)
    prio = opts.realtime_priority if opts.realtime_priority is not None else (0 if lockstep else 50)
    # node keys as '/**/<name>': a plain '<name>' key matches only a node in the root namespace
    out = {
        '/**': {'ros__parameters': common},
        # /clock subscribers in lockstep: the time sources of the three sim-time nodes and the recorder's own
        # and the other three nodes' word that their side of every match is there (spin.ReadyAnnouncer)
        '/**/sim_plant': {'ros__parameters': {
            'plant': plant, 'wait_for_subscribers': 3,
            'wait_for_clock_subscribers': 4 if lockstep else 0,
            'wait_for_ready': [f'{ns}/{n}/ready' for n in NODES if n != 'sim_plant'],
            'stats_file': str(stats / 'sim_plant.json')}},
        # autostart: the runner's controller is configured and activated at start-up (lifecycle)
        '/**/computed_torque_controller': {'ros__parameters': {
            'wait_for_subscribers': 2, 'wait_for_tracking_subscribers': 1,
            'announce_ready': True, 'autostart': True,
            'stats_file': str(stats / 'computed_torque_controller.json')}},
        # ready once its setpoints reach the controller and the recorder (both volatile readers)
        '/**/trajectory_publisher': {'ros__parameters': {
            'stats_file': str(stats / 'trajectory_publisher.json'),
            'announce_ready': True, 'wait_for_setpoint_subscribers': 2}},
        '/**/bag_recorder': {'ros__parameters': {
            'bag_path': str(bag), 'topics': topics, 'announce_ready': True,
            'stats_file': str(stats / 'bag_recorder.json'),
            'expected_counts_file': str(stats / EXPECTED_COUNTS)}},
    }
    for name in NODES:
        helper_prio = max(int(prio) - HELPER_PRIORITY_OFFSET, 1) if prio else 0
        out[f'/**/{name}']['ros__parameters']['realtime_priority'] = (
            int(prio) if name in LOOP_NODES else helper_prio)
    return out


def namespace_prefix(namespace: str | None) -> str:
    """'/arm1' for 'arm1' or '/arm1' ('' for none); ConfigError unless a valid ROS namespace."""
    import re
    if not namespace or namespace == '/':
        return ''
    ns = '/' + namespace.strip('/')
    if not re.fullmatch(r'(/[A-Za-z][A-Za-z0-9_]*)+', ns) or '__' in ns:
        raise ConfigError(f'--namespace: {namespace!r} is not a ROS namespace (e.g. arm1 or robots/arm1)')
    return ns


#: Prefix of the runner's work folders in the temporary directory (each holds runner.pid).
WORK_PREFIX = 'robot_control_run_'


def remove_stale_work_dirs() -> int:
    """Remove the work folders of runners that no longer run (a runner killed by SIGKILL leaves
    its folder behind); returns how many. A folder without a pid file is left alone."""
    removed = 0
    for folder in Path(tempfile.gettempdir()).glob(WORK_PREFIX + '*'):
        try:
            pid = int((folder / 'runner.pid').read_text())
        except (OSError, ValueError):
            continue
        if pid == os.getpid() or Path(f'/proc/{pid}').exists():
            continue
        shutil.rmtree(folder, ignore_errors=True)
        removed += 1
    return removed


#: The longest name the stack makes under its namespace (the controller's private topic).
_LONGEST_NAME = '/computed_torque_controller/tracking_error'


def check_names(ns: str, remaps: Sequence[str]) -> None:
    """The namespace and remaps by rcl's own rules (through rclpy), before any process starts:
    a namespace whose topics would be too long, or a remap side that is not a topic name, is
    refused in one line instead of a node dying at start-up."""
    if not ns and not remaps:
        return
    from rclpy.exceptions import InvalidNamespaceException, InvalidTopicNameException
    from rclpy.validate_full_topic_name import validate_full_topic_name
    from rclpy.validate_namespace import validate_namespace
    from rclpy.validate_topic_name import validate_topic_name

    def first_line(exc: Exception) -> str:
        return str(exc).splitlines()[0].rstrip(':')
    if ns:
        try:
            validate_namespace(ns)
            validate_full_topic_name(ns + _LONGEST_NAME)
        except (InvalidNamespaceException, InvalidTopicNameException) as exc:
            raise ConfigError(f'--namespace: {ns[:60]!r}{"..." if len(ns) > 60 else ""} ({len(ns)} '
                              f'characters): {first_line(exc)}') from None
    for remap in remaps:
        src, _, dst = remap.partition(':=')
        for side in (src, dst):
            try:
                if not side:
                    raise InvalidTopicNameException(side, 'topic name must not be empty', 0)
                validate_topic_name(side)
            except InvalidTopicNameException as exc:
                raise ConfigError(f'--remap {remap!r}: {side!r} is not a topic name '
                                  f'({first_line(exc)})') from None


def effective_params(opts: RunOptions, overrides: dict[str, Any],
                     params: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The params file with the run's `/**` overrides on top, as every node sees them (a copy)."""
    params = copy.deepcopy(dict(_params(opts, params)))
    merge_params(params, {k: v for k, v in overrides['/**']['ros__parameters'].items()
                          if k in ('controller', 'plant')})
    return params


def _last_line(path: Path, limit: int = 300) -> str:
    """A node's last log line, capped: the one line that says why it ended ('' if none)."""
    try:
        lines = [ln.strip() for ln in path.read_text(errors='replace').splitlines() if ln.strip()]
    except OSError:
        return ''
    line = lines[-1] if lines else ''
    return line if len(line) <= limit else line[:limit] + '...'


def _reason(name: str, log: Path) -> str:
    """Why a node that exited by itself did: the failure its stats name (the recorder's full
    disk), else its last log line."""
    try:
        failure = json.loads(log.with_name(f'{name}.json').read_text()).get('failure')
    except (OSError, ValueError, AttributeError):
        failure = None
    return str(failure) if failure else _last_line(log)


def _import_bag_types() -> None:
    try:
        import rosbags.typesys.stores.ros2_jazzy  # noqa: F401
    except ImportError:   # load_run says so, with its own message
        pass


def how_it_ended(code: int) -> str:
    """'killed by SIGKILL' or 'exited with code 1'."""
    if code < 0:
        try:
            return f'killed by {signal.Signals(-code).name}'
        except ValueError:
            return f'killed by signal {-code}'
    return f'exited with code {code}'


#: How long a node may take to stop on SIGINT, then on SIGTERM, before SIGKILL. The recorder
#: gets longer: it takes what is queued and finishes the bag.
STOP_WAIT = 10.0
RECORDER_STOP_WAIT = 30.0
#: The recorder's expected_counts_file, in the run's work folder (expect_recorded).
EXPECTED_COUNTS = 'bag_recorder.expected.json'
TERM_WAIT = 5.0
#: The exit codes of a node that stopped as asked: done (0), or SIGINT (-2 if it died of the
#: signal, 130 from its own handler).
CLEAN_EXITS = (0, -2, 130)
#: Stop order in every ending: the plant first (the run ends; while it runs without commands it
#: holds its safe action), then the helpers, the recorder last so it records all of it.
STOP_ORDER = ('sim_plant', 'trajectory_publisher', 'computed_torque_controller', 'bag_recorder')


def stop_node(proc: Process, timeout: float = STOP_WAIT) -> int:
    """SIGINT, a bounded wait, SIGTERM, a bounded wait, then SIGKILL; returns the exit code."""
    for sig, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, TERM_WAIT)):
        if proc.poll() is not None:
            break
        proc.send_signal(sig)
        try:
            proc.wait(wait)
        except subprocess.TimeoutExpired:
            continue
    if proc.poll() is None:
        proc.kill()
        proc.wait()
    return int(proc.returncode)


def stop_nodes(procs: dict[str, Process],
               before_recorder: Callable[[], None] | None = None) -> dict[str, int]:
    """The runner's ending: stop the given nodes in STOP_ORDER (the recorder last), each with
    SIGINT, SIGTERM, SIGKILL and a bounded wait before each; returns the exit codes. The
    helpers between the plant and the recorder have no order among them: they stop together.
    `before_recorder` runs once they have stopped (expect_recorded): the recorder then takes their
    last messages and exits on its own; SIGINT only if it has not within RECORDER_STOP_WAIT."""
    codes: dict[str, int] = {}
    first, *helpers, last = STOP_ORDER
    if first in procs:
        codes[first] = stop_node(procs[first], STOP_WAIT)
    present = [name for name in helpers if name in procs]
    with ThreadPoolExecutor(max_workers=max(len(present), 1)) as pool:
        codes.update(zip(present, pool.map(lambda n: stop_node(procs[n], STOP_WAIT), present), strict=True))
    if last in procs:
        if before_recorder is not None and procs[last].poll() is None:
            try:
                before_recorder()
                procs[last].wait(RECORDER_STOP_WAIT)   # it finishes on its own, once it has them
            except (OSError, subprocess.TimeoutExpired):
                pass   # no file written (a full disk), or a recorder that did not finish: the signals
        codes[last] = stop_node(procs[last], RECORDER_STOP_WAIT)
    return codes


def node_command(name: str, opts: RunOptions, overrides_file: Path) -> list[str]:
    """The command line of stack node ``name`` (a key of NODES), as the runner starts it."""
    cmd = [sys.executable, '-m', NODES[name], '--ros-args', '--params-file', str(Path(opts.config).resolve()),
           '--params-file', str(overrides_file)]
    if opts.mode == 'lockstep' and name != 'sim_plant':
        cmd += ['-p', 'use_sim_time:=true']
    ns = namespace_prefix(opts.namespace)
    if ns:  # the whole stack moves, its sim time too (/clock is global by convention)
        cmd += ['-r', f'__ns:={ns}', '-r', f'/clock:={ns}/clock']
    for remap in opts.remaps:
        cmd += ['-r', remap]
    return cmd


def start_node(name: str, opts: RunOptions, overrides_file: Path, log_path: Path,
               env: dict[str, str]) -> Process:
    """Start one node as the runner does: its output in ``log_path``, in its own session, and
    SIGTERM should this process die (so no node outlives it)."""
    return spawn_node(node_command(name, opts, overrides_file), log_path, env)


def spawn_node(cmd: list[str], log_path: Path, env: dict[str, str]) -> Process:
    """Start ``python -m module args`` (``cmd``) as a node: forked from the fork server, which
    has imported the nodes already (:mod:`~robot_control.launch.forkserver`), or with exec
    under ``ROBOT_CONTROL_SPAWN=exec`` or when the server cannot start it."""
    with open(log_path, 'wb') as log:
        if forkserver.enabled(env) and cmd[1:2] == ['-m']:
            try:
                return forkserver.server_for(env, list(NODES.values())).spawn(
                    cmd[2], cmd[3:], env, log.fileno(), log.fileno())
            except forkserver.ForkServerError:
                pass
        return subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, preexec_fn=die_with_parent)


def die_with_parent() -> None:
    """In the child: its own session (a terminal's Ctrl-C reaches only the runner, which stops the
    nodes in order), and SIGTERM should the runner die, so no node outlives it."""
    import ctypes
    os.setsid()
    try:
        ctypes.CDLL('libc.so.6', use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def bag_state(bag: Path) -> str:
    """Once every node has stopped: one phrase on the bag: finalised by the recorder (with its
    message count), or repaired here (reindex) when the recorder could not finish it, or what to do."""
    # the reader logs what it finds in an unfinished file; the phrase says it in one line
    log = logging.getLogger('robot_control.bag')
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        return _check_or_repair(bag)
    finally:
        log.setLevel(level)


def _check_or_repair(bag: Path) -> str:
    from robot_control.bag import BagReader, reindex
    from robot_control.bag.writer import RESERVE_NAME
    if not bag.is_dir():
        return f'no bag was written at {bag}'
    (bag / RESERVE_NAME).unlink(missing_ok=True)  # a killed recorder's reserve: room for the repair
    try:
        with BagReader(bag) as reader:
            if reader.indexed and (bag / 'metadata.yaml').is_file():
                return f'bag {bag} finalised with {reader.message_count} messages'
    except Exception:  # noqa: BLE001 - unreadable as it is: the repair says more
        pass
    try:
        out = reindex(bag)
    except Exception as exc:  # noqa: BLE001 - any failure to repair is the answer
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        return (f'bag {bag} is not finalised and could not be repaired ({first}); '
                f'`robot-control bag reindex {bag}` recovers what was written once there is room')
    return (f'bag {bag} was not finalised by the recorder; '
            f'repaired by reindex: {out["message_count"]} messages')


def read_stats(work: Path) -> dict[str, Any]:
    """Each node's stats file (written atomically at its exit); a node killed before it wrote one has none."""
    stats: dict[str, Any] = {}
    for name in NODES:
        try:
            stats[name] = json.loads((work / f'{name}.json').read_text())
        except (OSError, ValueError):
            pass
    return stats


def _save_logs(work: Path, bag: Path) -> str:
    """Copy the node logs and stats into <bag>/run; '' or the phrase saying why not."""
    if not bag.is_dir():
        return ''
    dest = bag / 'run'
    try:
        dest.mkdir(exist_ok=True)
        for f in sorted(work.iterdir()):
            shutil.copy(f, dest / f.name)
    except OSError as exc:  # e.g. the bag's disk is full: say so, never instead of why the run ended
        # all or nothing: no half-copied log, and the room stays free for `bag reindex`
        shutil.rmtree(dest, ignore_errors=True)
        return f'node logs not saved in {dest} ({exc.strerror or exc})'
    return ''


def run(opts: RunOptions) -> dict[str, Any]:
    """Run one case on the stack; returns the summary (raises RunError, RunInterrupted or ConfigError).
    The bag directory is locked for the run (:class:`~robot_control.bag.BagLock`): a second run on
    the same ``--bag`` is refused before any process starts."""
    opts = dataclasses.replace(opts, config=resolve_params_file(opts.config))
    # default name: to the millisecond and with the runner's pid, so two runs started together never collide
    stamp = time.strftime('%Y%m%d_%H%M%S') + f'_{time.time_ns() // 1_000_000 % 1000:03d}_{os.getpid()}'
    bag = Path(opts.bag) if opts.bag else (
        Path('runs') / f'{opts.law or "run"}_{opts.case or "default"}_{stamp}')
    lock = lock_bag_dir(bag, '--bag')
    try:
        return _run(dataclasses.replace(opts, bag=bag))
    finally:
        lock.release()


def lock_bag_dir(bag: Path, what: str) -> BagLock:
    """Check where ``bag`` would go, create its parent, and lock it (ConfigError in one line)."""
    if bag.exists():
        raise ConfigError(f'{what}: {bag} already exists; choose a new directory')
    if bag.resolve().parts[1:2] in (('proc',), ('sys',), ('dev',)):
        raise ConfigError(f'{what}: {str(bag)!r} is in a kernel file system, not a place for a bag')
    try:
        bag.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f'{what}: cannot create {str(bag.parent)!r}: {exc.strerror or exc}') from None
    if not os.access(bag.parent, os.W_OK | os.X_OK):  # the recorder would fail to create it, after start-up
        raise ConfigError(f'{what}: {str(bag.parent)!r} is not writable')
    try:
        return BagLock(bag).acquire()
    except (BagError, OSError) as exc:
        raise ConfigError(f'{what}: {exc.strerror if isinstance(exc, OSError) else exc}') from None


def _run(opts: RunOptions) -> dict[str, Any]:
    assert opts.bag is not None
    bag = Path(opts.bag)
    if opts.mode not in ('lockstep', 'realtime'):
        raise ConfigError(f'--mode: expected lockstep or realtime, got {opts.mode!r}')
    if opts.realtime_priority is not None and not 0 <= opts.realtime_priority <= 99:
        raise ConfigError(f'--realtime-priority: expected 0..99, got {opts.realtime_priority}')
    ns = namespace_prefix(opts.namespace)
    bad = [r for r in opts.remaps if ':=' not in r or r.startswith('__')]
    if bad:
        raise ConfigError(f'--remap: expected from:=to (and not __ns or __node, which name the stack), '
                          f'got {bad}')
    check_names(ns, opts.remaps)
    if opts.rate_hz is not None and not (np.isfinite(opts.rate_hz) and 1.0 <= opts.rate_hz <= 10000.0):
        raise ConfigError(f'--rate: expected 1..10000 Hz, got {opts.rate_hz}')
    # read and checked once (every node's parameters, by the nodes' own schema, before any process
    # starts); `params` (the merged /**) goes to every builder below
    params = read_checked(opts.config).params
    commands = '/' + command_topic(opts, params)   # the run's command topic (the namespace goes before it)
    duration = case_duration(params, opts.case)
    if bag.exists():
        raise ConfigError(f'--bag: {bag} already exists; choose a new directory')
    # validate the effective configuration here, so a bad option fails before any process starts
    planned = stack_overrides(opts, duration, Path('.'), bag.resolve(), params)
    check_params_file(planned, 'the run\'s overrides')
    eff = effective_params(opts, planned, params)
    true_model = build_model(eff)
    est = estimate_model(eff, true_model)
    law = build_law(eff, est)
    check_law_mode(law.name, plant_mode(eff))  # before any process: the controller would refuse it
    unstable = check_sampled_stability(eff, law, float(schema_value(eff, 'plant.rate_hz')))
    if unstable:
        print(f'robot-control run: warning: {unstable}', file=sys.stderr, flush=True)
    trajectory = build_trajectory(eff, true_model, opts.case)
    plant_overrides = sorted(k for k in ('friction', 'effort_limits',
                                         'initial_positions') if k in eff.get('plant', {}))
    remove_stale_work_dirs()
    ros_env.remove_stale_shm_segments()
    work = Path(tempfile.mkdtemp(prefix=WORK_PREFIX))
    rate = float(schema_value(eff, 'plant.rate_hz'))

    def offline_run() -> Any:
        return simulate(true_model, law, trajectory, duration, rate_hz=rate,
                        substeps=int(schema_value(eff, 'plant.substeps')),
                        feedforward=law.name == 'feedforward', servo=build_servo(eff, true_model.dof),
                        noise=encoder_noise(eff))
    background: Background | None = None
    offline_result: Any = None
    (work / 'runner.pid').write_text(str(os.getpid()))
    procs: dict[str, Process] = {}
    logs: dict[str, Path] = {}
    stats: dict[str, Any] = {}
    failure = ''       # why the run did not complete, one phrase; '' when it did
    bag_note = logs_note = ''
    interrupted = False
    domain: int | None = None
    try:
        overrides = stack_overrides(opts, duration, work, bag.resolve(), params)
        (work / 'overrides.yaml').write_text(yaml.safe_dump(overrides))
        domain = opts.domain_id if opts.domain_id is not None else ros_env.allocate_domain_id()
        env = ros_env.ros_environment(domain, allow_network=opts.allow_network)
        if opts.on_start is not None:
            opts.on_start(domain)
        wall0 = time.monotonic()
        run_wall = 0.0
        try:
            for name in NODES:
                logs[name] = work / f'{name}.log'
                procs[name] = start_node(name, opts, work / 'overrides.yaml', logs[name], env)
            if opts.compare_offline and not plant_overrides:
                background = Background(offline_run, work / 'offline.pickle')
            # the bag's message types, for load_run at the end (0.16 s of imports), while the run runs
            threading.Thread(target=_import_bag_types, daemon=True).start()
            limit = 120.0 + duration * (20.0 if opts.mode == 'lockstep' else 2.0)
            failure = _watch(procs, logs, wall0, limit)
            run_wall = time.monotonic() - wall0
        except KeyboardInterrupt:
            interrupted = True
        finally:
            # every ending: in order, gracefully first, the recorder last, once it has what they sent
            codes = stop_nodes(procs, lambda: expect_recorded(work, opts.mode, ns, commands))
        bad = {n: c for n, c in codes.items() if c not in CLEAN_EXITS}
        if not failure and not interrupted and bad:
            failure = f'nodes exited with errors {bad}: ' + '; '.join(_last_line(logs[n]) for n in bad)
        bag_note = bag_state(bag)
        stats = read_stats(work)
        logs_note = _save_logs(work, bag)
        if background is not None and not failure and not interrupted:
            offline_result = background.result()
    finally:
        if background is not None:
            background.cancel()  # only if the run did not complete
        for p in procs.values():  # only if stopping itself was cut short (a second Ctrl-C)
            if p.poll() is None:
                p.kill()
                p.wait()
        if domain is not None and opts.domain_id is None:
            ros_env.release_domain_id(domain)
        shutil.rmtree(work, ignore_errors=True)
    plant_stats = stats.get('sim_plant', {})
    notes = '; '.join(n for n in (bag_note, logs_note) if n)
    if interrupted:
        raise RunInterrupted(f'interrupted after {plant_stats.get("states", 0)} states; {notes}')
    if failure:
        states = f' after {plant_stats["states"]} states' if 'states' in plant_stats else ''
        raise RunError(f'{failure}; run stopped{states}; {notes}')
    if not plant_stats.get('completed', False):
        # the plant exited 0 without running the case: its own SIGINT/SIGTERM, not the runner's
        raise RunInterrupted('sim_plant was stopped from outside after '
                             f'{plant_stats.get("states", 0)} states of '
                             f'{int(plant_stats.get("steps_planned") or 0) + 1}; {notes}')
    try:
        data = load_run(bag, true_model)
    except ValueError as exc:
        raise RunError(f'the run recorded no usable tracking data ({exc}); '
                       f'node logs are in {bag / "run"}') from None
    summary: dict[str, Any] = {
        'bag': str(bag), 'mode': opts.mode, 'plant_mode': plant_mode(eff), 'law': law.name, 'case': opts.case,
        'duration_s': duration,
        'domain_id': domain, 'wall_time_s': run_wall, 'rate_hz': rate,
        'steps_per_second': _steps_per_second(plant_stats),
        'tracking': tracking_summary(data), 'timing': timing_summary(data, 1.0 / rate),
        'messages': check_counts(stats, data.counts, opts.mode, ns, commands),
        'namespace': ns or '/', 'node_stats': stats,
        # states on the topic that are not the plant's (another publisher): excluded, not judged
        'excluded_states': dict(data.excluded_states),
    }
    condition = getattr(trajectory, 'condition', None)   # an excitation case: of its regressor
    if condition is not None:
        summary['excitation_condition'] = float(condition)
    if opts.compare_offline and plant_overrides:
        summary['offline_comparison'] = (f'skipped: plant.{", plant.".join(plant_overrides)} '
                                         'differ from the offline plant')
    elif opts.compare_offline:
        offline = offline_result if offline_result is not None else offline_run()
        # row k of the bag is paired with offline step k by its stamp, not by its position: a
        # realtime plant that missed a tick publishes no state for it (lockstep: the same thing)
        ks = offline_steps(data, rate)
        rows = ks < len(offline.q)
        off = sim_run_data(offline, list(true_model.joint_names))
        summary['offline_max_abs_diff'] = {
            'q': float(np.max(np.abs(offline.q[ks[rows]] - data.q[rows]))),
            'tau': float(np.max(np.abs(offline.tau[ks[rows]] - data.tau[rows]))),
            'steps_compared': int(rows.sum()),
            'steps_offline': len(offline.q), 'steps_bag': len(data.q)}
        summary['offline_tracking'] = tracking_summary(off)
        summary['offline_saturations'] = offline.saturations
    if logs_note:
        summary['warning'] = logs_note
    summary['health'] = health(summary)
    return summary


class Background:
    """``fn()`` in a forked child at low priority (nice 10), beside the run: the offline
    comparison costs no wall time when a core has room. A thread would not do: its pure-Python
    stepping took the GIL from an interrupted run's ending for over 30 s beside two CPU hogs.
    :meth:`result` gives the child's result, or computes it here should the child have failed."""

    def __init__(self, fn: Any, path: Path) -> None:
        self.fn, self.path, self.pid = fn, path, 0
        try:
            pid = os.fork()
        except OSError:
            return
        if pid == 0:  # the child: compute, write, and leave without any of the parent's cleanup
            code = 1
            try:
                os.nice(10)
                with open(path, 'wb') as f:
                    pickle.dump(fn(), f)
                code = 0
            finally:
                os._exit(code)
        self.pid = pid

    def result(self) -> Any:
        if self.pid:
            _, status = os.waitpid(self.pid, 0)
            self.pid = 0
            if status == 0:
                with open(self.path, 'rb') as f:
                    return pickle.load(f)  # noqa: S301 (our own child wrote it)
        return self.fn()

    def cancel(self) -> None:
        if self.pid:
            os.kill(self.pid, signal.SIGKILL)
            os.waitpid(self.pid, 0)
            self.pid = 0


def offline_steps(data: Any, rate_hz: float) -> np.ndarray:
    """The offline step index of each row of a stack run, from its state stamps."""
    if data.state_stamp_ns is None:
        return np.arange(len(data.q))
    return np.rint((data.state_stamp_ns - data.state_stamp_ns[0]) / period_ns(rate_hz)).astype(np.int64)


def _watch(procs: dict[str, Process], logs: dict[str, Path], wall0: float,
           limit: float) -> str:
    """Wait for the plant to finish the case; '' if it did, else one phrase naming the node
    that ended the run and how (a recorder that stopped says why in its stats)."""
    plant = procs['sim_plant']
    while plant.poll() is None:
        for name, p in procs.items():
            if name != 'sim_plant' and p.poll() is not None:
                return f'{name} {how_it_ended(p.returncode)}' + (
                    f': {_reason(name, logs[name])}' if p.returncode > 0 else '')
        if time.monotonic() - wall0 > limit:
            return f'sim_plant did not finish within {limit:.0f} s: {_last_line(logs["sim_plant"])}'
        time.sleep(0.02)
    if plant.returncode != 0:  # a signal says it all; an exit code comes with the plant's last line
        return f'sim_plant {how_it_ended(plant.returncode)}' + (
            f': {_last_line(logs["sim_plant"])}' if plant.returncode > 0 else '')
    return ''


def health(s: dict[str, Any]) -> dict[str, Any]:
    """The run's counters and the verdict: 'ok' or what crossed a threshold."""
    plant = s['node_stats'].get('sim_plant', {})
    ctl = s['node_stats'].get('computed_torque_controller', {})
    h: dict[str, Any] = {k: int(plant.get(k, 0)) for k in (
        'safe_steps', 'timeouts', 'late_commands', 'late_steps', 'unpaired_commands', 'rejected_commands',
        'missed_ticks', 'saturated_steps', 'feed_holds', 'position_limit_steps', 'velocity_limit_steps')}
    h['controller_saturations'] = int(ctl.get('saturations', 0))
    # judged at the plant (its own clock): the recorder's reception times are only what the recorder saw
    h['on_time_fraction'] = plant.get('on_time_fraction', s['timing'].get('on_time_fraction'))
    problems = []
    for key, what in (('safe_steps', 'safe steps'), ('unpaired_commands', 'unpaired commands')):
        if h[key]:
            problems.append(f'{h[key]} {what}')
    periods = int(plant.get('states', 0)) + h['missed_ticks']
    h['missed_fraction'] = h['missed_ticks'] / periods if periods else 0.0
    if h['missed_fraction'] > MAX_MISSED_FRACTION:
        problems.append(f'{h["missed_ticks"]} missed ticks ({h["missed_fraction"] * 100:.2f} % of '
                        f'{periods} periods, > {MAX_MISSED_FRACTION * 100:g} %)')
    offline_sat = s.get('offline_saturations')
    if offline_sat is not None and h['controller_saturations'] > offline_sat:
        problems.append(f'{h["controller_saturations"]} saturated commands (offline {offline_sat})')
    if s['mode'] == 'realtime':
        on = h['on_time_fraction']
        if on is not None and on < MIN_ON_TIME:
            problems.append(f'{on * 100:.2f} % of commands on time (< {MIN_ON_TIME * 100:g} %)')
        if 'offline_tracking' in s:
            key = 'max_tip_error' if 'max_tip_error' in s['tracking'] else 'max_joint_error'
            ratio = s['tracking'][key] / max(s['offline_tracking'][key], 1e-12)
            h['tracking_ratio_to_offline'] = ratio
            if ratio > MAX_TRACKING_RATIO and s['tracking'][key] > RATIO_FLOOR:
                problems.append(f'{key.replace("_", " ")} {ratio:.2f}x offline (> {MAX_TRACKING_RATIO:g}x)')
    h['verdict'] = 'degraded: ' + ', '.join(problems) if problems else 'ok'
    h['degraded'] = bool(problems)
    return h


def _steps_per_second(plant: dict[str, Any]) -> float:
    wall = plant.get('stepping_wall_s') or 0.0
    return plant.get('states', 0) / wall if wall > 0 else 0.0


def check_counts(stats: dict[str, Any], bag_counts: dict[str, int], mode: str, ns: str = '',
                  commands: str = '/effort_controller/commands') -> dict[str, Any]:
    """Published (per node stats) vs recorded (bag) message counts, per topic.

    A node stopped by a signal in the middle of a publish says so (publish_counted's flag):
    that message may or may not be in the bag, so its topic is whole at n or n + 1.
    """
    published = published_counts(stats, mode, ns, commands)
    out: dict[str, Any] = {'topics': {}, 'all_recorded': True}
    for topic, (sent, in_flight) in published.items():
        got = bag_counts.get(topic, 0)
        out['topics'][topic] = row = {'published': sent, 'recorded': got}
        if in_flight:
            row['in_flight'] = in_flight
        if sent is None or not sent <= got <= sent + in_flight:
            out['all_recorded'] = False
    # recorded but not checkable: /diagnostics is on wall time, and its last may follow the recorder's stop
    out['also_recorded'] = {t: n for t, n in bag_counts.items() if t not in published}
    return out


def published_counts(stats: dict[str, Any], mode: str, ns: str = '',
                     commands: str = '/effort_controller/commands') -> dict[str, tuple[int | None, int]]:
    """Per topic the recorder records and can check: (messages published by the node stats, 1 if the
    node was stopped in the middle of a publish else 0)."""
    plant = stats.get('sim_plant', {})
    ctl = stats.get('computed_torque_controller', {})
    pub = stats.get('trajectory_publisher', {})
    sources = {'/joint_states': (plant, 'states'), commands: (ctl, 'commands'),
               '/computed_torque_controller/tracking_error': (ctl, 'tracking_error_messages'),
               '/desired_trajectory': (pub, 'setpoint_messages')}
    if plant.get('feed_hold_messages'):  # a bag has no channel for a topic that had no message
        sources['/feed_hold'] = (plant, 'feed_hold_messages')
    if mode == 'lockstep':
        sources['/clock'] = (plant, 'clock')  # remapped with the namespace, as the rest
    return {ns + topic: (node.get(key), int(node.get(key + ros_env.IN_FLIGHT, 0)))
            for topic, (node, key) in sources.items()}


def expect_recorded(work: Path, mode: str, ns: str = '',
                    commands: str = '/effort_controller/commands') -> None:
    """Once the publishers have stopped: write what they published for the recorder
    (its expected_counts_file), which takes messages until it has them all before it finishes."""
    counts = {t: n for t, (n, _) in published_counts(read_stats(work), mode, ns, commands).items() if n}
    tmp = work / (EXPECTED_COUNTS + '.tmp')
    tmp.write_text(json.dumps(counts))
    tmp.replace(work / EXPECTED_COUNTS)


def format_summary(s: dict[str, Any]) -> str:
    tr, tm = s['tracking'], s['timing']
    case = f"case {s['case']}" if s['case'] else f"no case (trajectory.duration {s.get('duration_s', 0):g} s)"
    if 'excitation_condition' in s:   # what identify will have to work with
        case += f" (excitation, regressor condition number {s['excitation_condition']:.3g})"
    lines = [f"run: {s['law']} / {case} / {s['mode']}  ->  bag {s['bag']}",
             f"  steps {tr['steps']}  wall {s['wall_time_s']:.2f} s  ({s['steps_per_second']:.0f} steps/s, "
             f"{s['steps_per_second'] / s['rate_hz']:.1f}x real time while stepping)",
             f"  max |e_q| {tr['max_joint_error']:.3e} rad   per joint " +
             ' '.join(f'{v:.3e}' for v in tr['max_joint_error_per_joint'])]
    if 'max_tip_error' in tr:
        lines.append(f"  max tip error {tr['max_tip_error']:.3e} m   |e_x| {tr['max_tip_error_x']:.3e}  "
                     f"|e_y| {tr['max_tip_error_y']:.3e}")
    if s.get('plant_mode') == 'servo':   # the commands are the servo's position references
        lines.append('  peak |theta*| ' + ' '.join(f'{v:.3f}' for v in tr['peak_torque'])
                     + ' rad (position references)')
    else:
        lines.append('  peak |tau| ' + ' '.join(f'{v:.1f}' for v in tr['peak_torque']) + ' N m')
    if 'state_to_command_latency_s' in tm:
        lat = tm['state_to_command_latency_s']
        lines.append(f"  state->command latency p50 {lat['p50'] * 1e3:.2f} ms  p99 {lat['p99'] * 1e3:.2f} ms")
    if 'on_time_fraction' in tm and s['mode'] == 'realtime':  # lockstep is in order by construction
        lines.append(f"  commands before next state {tm['on_time_fraction'] * 100:.2f} %")
    msgs = s['messages']
    lines.append('  messages (published/recorded): ' + ', '.join(
        f"{t} {v['published']}{' (+1 in flight)' if v.get('in_flight') else ''}/{v['recorded']}"
        for t, v in msgs['topics'].items()) +
        ('' if msgs['all_recorded'] else '   MISMATCH'))
    if 'offline_max_abs_diff' in s:
        d = s['offline_max_abs_diff']
        unit = 'rad (theta*)' if s.get('plant_mode') == 'servo' else 'N m'
        lines.append(f"  {s['mode']} vs offline sampled: max |dq| {d['q']:.3e} rad, max |dtau| "
                     f"{d['tau']:.3e} {unit} "
                     f"over {d['steps_compared']} steps")
    if 'excluded_states' in s:
        lines.append(f"  excluded states: {excluded_text(s['excluded_states'])}")
    for key in ('warning', 'offline_comparison'):
        if key in s:
            lines.append(f'  {key}: {s[key]}')
    h = s.get('health')
    if h:
        on = h.get('on_time_fraction')
        lines.append(f"  health: safe steps {h['safe_steps']}, timeouts {h['timeouts']}, late commands "
                     f"{h['late_commands']} (held steps {h['late_steps']}), unpaired "
                     f"{h['unpaired_commands']}, "
                     f"rejected {h['rejected_commands']}, missed ticks {h['missed_ticks']}, saturations "
                     f"{h['controller_saturations']}, feed holds {h['feed_holds']}"
                     + (f", on time {on * 100:.2f} %" if on is not None and s['mode'] == 'realtime' else ''))
        if h.get('position_limit_steps') or h.get('velocity_limit_steps'):
            # the URDF's limits are counted, not enforced (the law's doing, as offline): said, not judged
            lines.append(f"  beyond the URDF's limits: position {h['position_limit_steps']} steps, "
                         f"velocity {h['velocity_limit_steps']} steps")
        if 'tracking_ratio_to_offline' in h:
            lines.append(f"  tracking {h['tracking_ratio_to_offline']:.2f}x the offline simulation "
                         f"(bound {MAX_TRACKING_RATIO:g}x)")
        lines.append(f"  verdict: {h['verdict']}")
    return '\n'.join(lines)

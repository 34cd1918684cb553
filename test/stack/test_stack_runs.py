"""Whole-stack runs: four node processes over DDS (loopback, a private domain per run).

The lecture's fast case with the computed-torque law and its uncertain model (10 % mass,
5 % CG error).  Lockstep: once through the CLI (``robot-control run ... --json``), once
through ``runner.run``; both must equal the offline sampled simulation at every step, and
each other bit for bit.  Realtime: tracking stays within a band of the offline result.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from support.frames import tip_from_transforms
from support.stack import CHILD_ENV, CONFIG, REPO
from trajectory_msgs.msg import JointTrajectory

from robot_control.bag import BagReader
from robot_control.core.simulate import SimResult, simulate, step_time
from robot_control.launch.runner import RunError, RunOptions, run
from robot_control.params.config import build_law, build_model, build_trajectory, estimate_model, load_params
from robot_control.ros.messages import setpoint_points, stamp_ns
from robot_control.ros.names import COMMAND_TOPIC, SETPOINT_TOPIC, STATE_TOPIC, TRACKING_ERROR_TOPIC

MASS_ERROR, COM_ERROR = 0.10, 0.05
PERIOD_NS = 5_000_000
STEPS = 401               # 2 s at 200 Hz, states 0..400
RUN_TIMEOUT = 240.0
TYPES = {STATE_TOPIC: JointState, COMMAND_TOPIC: Float64MultiArray, TRACKING_ERROR_TOPIC: JointState,
         SETPOINT_TOPIC: JointTrajectory, '/clock': Clock, '/feed_hold': DiagnosticArray,
         '/diagnostics': DiagnosticArray}
ARM_TOPICS = ('/tf', '/robot_description')


def options(bag: Path, mode: str) -> RunOptions:
    return RunOptions(config=CONFIG, law='computed_torque', case='fast', mode=mode, bag=bag,
                      mass_error=MASS_ERROR, com_error=COM_ERROR)


@pytest.fixture(scope='module')
def offline() -> SimResult:
    """The offline sampled simulation of the same case, built from the same params file."""
    params = load_params(CONFIG)
    true_model = build_model(params)
    law = build_law(params, estimate_model(params, true_model, mass=MASS_ERROR, com=COM_ERROR),
                    'computed_torque')
    return simulate(true_model, law, build_trajectory(params, true_model, 'fast'), 2.0, rate_hz=200.0,
                    substeps=10)


@pytest.fixture(scope='module')
def cli_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """`robot-control run ... --json` as a user runs it (it picks its own private domain)."""
    bag = tmp_path_factory.mktemp('cli') / 'lockstep'
    cmd = [str(Path(sys.executable).with_name('robot-control')), 'run', str(CONFIG), '--law',
           'computed_torque',
           '--case', 'fast', '--mode', 'lockstep', '--bag', str(bag), '--mass-error', str(MASS_ERROR),
           '--com-error', str(COM_ERROR), '--json']
    env = {k: v for k, v in CHILD_ENV.items() if k != 'ROS_DOMAIN_ID'}  # a user who set none
    res = subprocess.run(cmd, env=env, cwd=REPO, capture_output=True, text=True, timeout=RUN_TIMEOUT)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    summary = json.loads(res.stdout)
    assert Path(summary['bag']) == bag
    return summary


@pytest.fixture(scope='module')
def api_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    return run(options(tmp_path_factory.mktemp('api') / 'lockstep', 'lockstep'))


#: A realtime run counts as kept up when this fraction of commands beat the next state.
ON_TIME = 0.98
RT_ATTEMPTS = 3
#: Load average per CPU above which a realtime run that never kept up is skipped, not failed.
OVERLOAD = 1.5


def motion_errors(summary: dict[str, Any]) -> tuple[float, float, float]:
    """(max |e_q| of the run, of the offline simulation, start hold in s) over the motion.

    The runner holds the start in realtime so that the nodes are warm before the arm moves
    (its start-up brake steps and first slow commands fall in the hold), so tracking is
    compared from the first setpoint that leaves the start point on, in the run (from the
    bag) and offline (from the end of the same hold)."""
    ref, delay, _ = offline_like(summary)
    d = decoded(summary['bag'])
    sps = [p for _, m in d[SETPOINT_TOPIC] for p in setpoint_points(m)]
    start = list(sps[0][1].positions)
    moving = next(ns for ns, pt in sps if list(pt.positions) != start)
    err = np.array([m.position for _, m in d[TRACKING_ERROR_TOPIC] if stamp_ns(m.header.stamp) >= moving])
    k0 = int(round(delay * 1e9 / PERIOD_NS))
    assert len(err) > 0.9 * (len(ref.q) - k0), (len(err), len(ref.q), k0)
    return float(np.max(np.abs(err))), float(np.max(np.abs(ref.q_d[k0:] - ref.q[k0:]))), delay


def in_band(summary: dict[str, Any]) -> bool:
    try:
        got, ref_max, _ = motion_errors(summary)
    except AssertionError:  # a starved controller sent too few commands: not a run that kept up
        return False
    return ref_max / 3 < got < 3 * ref_max and got < 5e-3


@pytest.fixture(scope='module')
def realtime_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A realtime run.  With this law's gains a command that misses its 5 ms step (the plant
    then holds the previous one) makes the loop ring and saturate, and a CPU-starved
    controller can fall behind on setpoints and send nothing: on a machine too busy to keep
    up (other runs on its 2 cores) the run is repeated, at most RT_ATTEMPTS times; a run that
    kept up is always the verdict."""
    attempts: list[Any] = []
    for i in range(RT_ATTEMPTS):
        try:
            summary = run(options(tmp_path_factory.mktemp('rt') / f'realtime{i}', 'realtime'))
        except (RunError, ValueError) as exc:  # e.g. the bag has no tracking error at all
            attempts.append(f'run failed: {exc}')
            continue
        on_time = summary['timing'].get('on_time_fraction', 0.0)
        attempts.append((summary['tracking']['max_joint_error'], on_time))
        if on_time >= ON_TIME or in_band(summary):
            summary['attempts'] = attempts
            return summary
    load = os.getloadavg()[0]
    if load > OVERLOAD * (os.cpu_count() or 1):
        # no run kept up and the machine is busy with more than this test: no verdict possible
        pytest.skip(f'realtime: machine overloaded (load average {load:.1f} on {os.cpu_count()} CPUs); '
                    f'no run kept up in {RT_ATTEMPTS} attempts: {attempts}')
    if isinstance(attempts[-1], str):
        raise AssertionError(f'no usable realtime run in {RT_ATTEMPTS} attempts: {attempts}')
    summary['attempts'] = attempts
    return summary


def decoded(bag: Path | str) -> dict[str, list[tuple[int, Any]]]:
    """topic -> [(log time, message)] in recorded order, decoded with rclpy."""
    out: dict[str, list[tuple[int, Any]]] = {}
    with BagReader(bag) as reader:
        assert reader.indexed
        for m in reader.messages():
            if m.topic in ARM_TOPICS:
                continue   # test_the_bag_shows_the_arm reads them, with rosbags (tf2_msgs has no wheel)
            out.setdefault(m.topic, []).append((m.log_time_ns, deserialize_message(m.data, TYPES[m.topic])))
    return out


def arrays(bag: Path | str) -> dict[str, np.ndarray]:
    d = decoded(bag)
    states = [m for _, m in d[STATE_TOPIC]]
    return {'stamp': np.array([stamp_ns(m.header.stamp) for m in states]),
            'q': np.array([m.position for m in states]), 'qd': np.array([m.velocity for m in states]),
            'tau': np.array([m.data for _, m in d[COMMAND_TOPIC]]),
            'err': np.array([m.position for _, m in d[TRACKING_ERROR_TOPIC]]),
            'err_stamp': np.array([stamp_ns(m.header.stamp) for _, m in d[TRACKING_ERROR_TOPIC]])}


def check_all_recorded(summary: dict[str, Any], lockstep: bool) -> None:
    msgs = summary['messages']
    topics = msgs['topics']
    assert msgs['all_recorded'] is True, topics
    expected = {STATE_TOPIC, COMMAND_TOPIC, TRACKING_ERROR_TOPIC,
                SETPOINT_TOPIC} | ({'/clock'} if lockstep else set())
    if summary['node_stats']['sim_plant'].get('feed_hold_messages'):  # a realtime run that held once
        expected.add('/feed_hold')
    assert set(topics) == expected
    for topic, v in topics.items():
        assert v['published'] == v['recorded'] > 0, (topic, v)
    if lockstep:  # one command per state (realtime: not for states before the first setpoints)
        assert topics[COMMAND_TOPIC]['recorded'] == topics[STATE_TOPIC]['recorded']
    # the bag itself holds what the summary says
    counts = {t: len(v) for t, v in decoded(summary['bag']).items()}
    # /diagnostics comes at 1 Hz of wall time from every node: no node can say how many the recorder
    # should hold (the last ones may come after it stopped), and a short lockstep run may end before
    # the first (L26: none in a 401-step run). test_diagnostics_stack.py checks them in realtime bags.
    counts.pop('/diagnostics', None)
    assert counts == {t: v['recorded'] for t, v in topics.items()}


@pytest.mark.parametrize('which', ['cli', 'api'])
def test_lockstep_run_records_everything_and_equals_offline(which: str, cli_run, api_run, offline) -> None:
    summary = cli_run if which == 'cli' else api_run
    assert summary['mode'] == 'lockstep' and summary['law'] == 'computed_torque' and summary['case'] == 'fast'
    check_all_recorded(summary, lockstep=True)
    assert summary['messages']['topics'][STATE_TOPIC]['recorded'] == STEPS
    d = summary['offline_max_abs_diff']
    assert d['steps_compared'] == d['steps_offline'] == d['steps_bag'] == STEPS
    assert d['q'] <= 1e-9 and d['tau'] <= 1e-9, d
    # recomputed here, from the bag, against our own offline simulation
    a = arrays(summary['bag'])
    assert len(offline.q) == STEPS
    np.testing.assert_array_equal(a['stamp'], np.arange(STEPS) * PERIOD_NS)
    assert np.max(np.abs(a['q'] - offline.q), axis=1).max() <= 1e-9
    assert np.max(np.abs(a['qd'] - offline.qd)) <= 1e-9
    assert a['tau'].shape == offline.tau.shape
    assert np.max(np.abs(a['tau'] - offline.tau)) <= 1e-9
    np.testing.assert_allclose(a['err'], offline.q_d - offline.q, rtol=0, atol=1e-9)
    assert summary['tracking']['max_joint_error'] == pytest.approx(np.max(np.abs(offline.q_d - offline.q)),
                                                                   abs=1e-9)


def test_the_bag_shows_the_arm(cli_run) -> None:
    """/robot_description once (latched) and /tf per state, read back by rosbags: the URDF is the
    arm's, and the chain of transforms to the tip is the model's forward kinematics of the state."""
    from rosbags.highlevel import AnyReader

    from robot_control.core.model import RobotModel
    from robot_control.params.config import robot_description_text
    params = load_params(CONFIG)
    model = build_model(params)
    with AnyReader([Path(cli_run['bag'])]) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert conns['/tf'].msgtype == 'tf2_msgs/msg/TFMessage'
        assert conns['/robot_description'].msgtype == 'std_msgs/msg/String'
        assert [q.durability.name for q in conns['/robot_description'].ext.offered_qos_profiles] == \
            ['TRANSIENT_LOCAL']
        text = [reader.deserialize(raw, 'std_msgs/msg/String').data
                for _, _, raw in reader.messages(connections=[conns['/robot_description']])]
        tfs = [reader.deserialize(raw, 'tf2_msgs/msg/TFMessage')
               for _, _, raw in reader.messages(connections=[conns['/tf']])]
        states = [reader.deserialize(raw, 'sensor_msgs/msg/JointState')
                  for _, _, raw in reader.messages(connections=[conns[STATE_TOPIC]])]
        setpoints = [reader.deserialize(raw, 'trajectory_msgs/msg/JointTrajectory')
                     for _, _, raw in reader.messages(connections=[conns[SETPOINT_TOPIC]])]
    desired = {divmod(ns, 1_000_000_000): np.array(pt.positions) for m in setpoints
               for ns, pt in setpoint_points(m)}
    assert text == [robot_description_text(params, model)]
    assert RobotModel.from_urdf(text[0], tip_frame='tip').joint_names == model.joint_names
    assert len(tfs) == len(states) == STEPS
    worst, path_error = 0.0, 0.0
    for tf, state in zip(tfs, states, strict=True):
        stamp = (state.header.stamp.sec, state.header.stamp.nanosec)
        assert {(t.header.stamp.sec, t.header.stamp.nanosec) for t in tf.transforms} == {stamp}
        root, tip = tip_from_transforms(tf)
        assert root == 'base_link'
        worst = max(worst, float(np.max(np.abs(tip - model.tip_position(np.array(state.position))))))
        path_error = max(path_error, float(np.linalg.norm(model.tip_position(desired[stamp]) - tip)))
    assert worst <= 1e-9, worst
    # the tip frame's path against the setpoints' is the run's own tip error
    assert path_error == pytest.approx(cli_run['tracking']['max_tip_error'], rel=1e-9, abs=1e-12)


@pytest.mark.parametrize('which', ['cli', 'api'])
def test_lockstep_bag_stamps_are_monotonic(which: str, cli_run, api_run) -> None:
    summary = cli_run if which == 'cli' else api_run
    d = decoded(summary['bag'])
    for topic, items in d.items():
        logs = [t for t, _ in items]
        assert all(b >= a for a, b in zip(logs, logs[1:], strict=False)), f'{topic}: log times go back'
        if topic == COMMAND_TOPIC:
            continue  # no header
        if topic == '/diagnostics':  # four publishers, each on its own clock: in order per node
            by_node: dict[str, list[int]] = {}
            for _, m in items:
                by_node.setdefault(m.status[0].name, []).append(stamp_ns(m.header.stamp))
            assert all(b >= a for v in by_node.values() for a, b in zip(v, v[1:], strict=False)), by_node
            continue
        stamps = [stamp_ns(m.clock) if topic == '/clock' else stamp_ns(m.header.stamp) for _, m in items]
        assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False)), \
            f'{topic}: stamps not strictly increasing'
    states = [stamp_ns(m.header.stamp) for _, m in d[STATE_TOPIC]]
    assert [stamp_ns(m.header.stamp) for _, m in d[TRACKING_ERROR_TOPIC]] == states
    assert [stamp_ns(m.clock) for _, m in d['/clock']] == states
    setpoints = [ns for _, m in d[SETPOINT_TOPIC] for ns, _ in setpoint_points(m)]
    assert setpoints == [k * PERIOD_NS for k in range(len(setpoints))]  # on the control grid, none missing
    # a top-up is one message (at most MAX_SETPOINT_POINTS): far fewer messages than setpoints
    assert max(len(m.points) for _, m in d[SETPOINT_TOPIC]) > 1
    assert setpoints[-1] >= states[-1]


def test_node_stats_keep_the_summary_keys(api_run) -> None:
    """The nodes keep bounded summaries (robot_control.core.stats), and their stats files keep the keys
    that the runner, the benches and users read: p50/p99/max/n per timing, one sample per step."""
    stats = api_run['node_stats']
    plant, ctl = stats['sim_plant'], stats['computed_torque_controller']
    for name, summary, n in (('step_us', plant['step_us'], plant['states'] - 1),
                             ('command_latency_us', plant['command_latency_us'], plant['commands'] - 1),
                             ('compute_us', ctl['compute_us'], ctl['commands'])):
        assert {'p50', 'p99', 'max', 'n'} <= set(summary), (name, summary)
        assert summary['n'] == n, (name, summary)
        assert 0 < summary['p50'] <= summary['p99'] <= summary['max'], (name, summary)
    assert plant['tick_lateness_us'] == {}  # lockstep has no ticks
    assert api_run['steps_per_second'] > 0 and api_run['health']['verdict'] == 'ok'


def test_two_lockstep_runs_give_identical_numbers(cli_run, api_run) -> None:
    a, b = arrays(cli_run['bag']), arrays(api_run['bag'])
    assert cli_run['bag'] != api_run['bag']
    for key in ('stamp', 'q', 'qd', 'tau', 'err', 'err_stamp'):
        assert a[key].shape == b[key].shape, key
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert cli_run['domain_id'] != 0 and api_run['domain_id'] != 0


class HeldStart:
    """``trajectory`` held at its start for ``delay_steps`` control steps, as the trajectory
    publisher's ``start_delay`` does (same float times: step_time of the shifted step)."""

    def __init__(self, trajectory, delay_steps: int, period_ns: int = PERIOD_NS) -> None:
        self.trajectory, self.delay_steps, self.period = trajectory, delay_steps, period_ns
        self.dof = trajectory.dof
        self.duration = trajectory.duration + delay_steps * period_ns / 1e9

    def sample(self, t: float):
        k = int(round(t * 1e9 / self.period))
        return self.trajectory.sample(step_time(max(k - self.delay_steps, 0), self.period))


def offline_like(summary: dict[str, Any]) -> tuple[SimResult, float, float]:
    """Offline sampled simulation of the run's own schedule: the start hold and the plant
    duration the runner gave the nodes (read back from the run's overrides.yaml)."""
    overrides = yaml.safe_load((Path(summary['bag']) / 'run' / 'overrides.yaml').read_text())
    delay = float(overrides['/**/trajectory_publisher']['ros__parameters'].get('start_delay', 0.0))
    duration = float(overrides['/**/sim_plant']['ros__parameters']['plant']['duration'])
    params = load_params(CONFIG)
    true_model = build_model(params)
    law = build_law(params, estimate_model(params, true_model, mass=MASS_ERROR, com=COM_ERROR),
                    'computed_torque')
    traj = HeldStart(build_trajectory(params, true_model, 'fast'), int(round(delay * 1e9 / PERIOD_NS)))
    return simulate(true_model, law, traj, duration, rate_hz=200.0, substeps=10), delay, duration


def test_realtime_run_tracks_within_band_of_offline(realtime_run, offline) -> None:
    summary = realtime_run
    assert summary['mode'] == 'realtime'
    check_all_recorded(summary, lockstep=False)
    got, ref_max, delay = motion_errors(summary)
    why = (f'max |e_q| over the motion {got:.3e} vs offline {ref_max:.3e} (start hold {delay} s; whole run '
           f'{summary["tracking"]["max_joint_error"]:.3e}); attempts (max |e_q|, on time) '
           f'{summary["attempts"]}')
    assert ref_max / 3 < got < 3 * ref_max, why
    assert got < 5e-3, why
    if delay == 0.0:
        assert ref_max == pytest.approx(float(np.max(np.abs(offline.q_d - offline.q))), abs=1e-12)
    h = summary['health']
    if not (h['late_steps'] or h['safe_steps'] or h['missed_ticks']):
        # every command on time: realtime ran the very steps of lockstep and offline, bit for bit
        assert summary['offline_max_abs_diff']['q'] == 0.0, summary['offline_max_abs_diff']
        assert summary['offline_max_abs_diff']['tau'] == 0.0, summary['offline_max_abs_diff']
    a = arrays(summary['bag'])
    # the summary's figure is the largest tracking error the controller reported
    assert np.max(np.abs(a['err'])) == pytest.approx(summary['tracking']['max_joint_error'], rel=0, abs=1e-12)
    assert np.all(np.diff(a['stamp']) > 0)

"""bag_replay over DDS (loopback, private domain; see conftest.py).

One real lockstep bag per module (``robot-control run``'s runner, 10 % mass / 5 % CG error).
Its states and setpoints replayed into a fresh controller give back the recorded commands;
the replay keeps the recorded timing (scaled by --rate), publishes /clock from the log times,
remaps, slices, loops, waits for subscribers, and plays bags it did not write (rosbags'
writer, a recording that was killed).
"""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from support.stack import (
    CHILD_ENV,
    CONFIG,
    CONTROLLER,
    REPO,
    START_TIMEOUT,
    Launcher,
    NodeProcess,
    TestNode,
    wait_until,
)

from robot_control.bag import BagReader
from robot_control.ros.messages import command_stamp, stamp_ns
from robot_control.ros.names import COMMAND_TOPIC, SETPOINT_TOPIC, STATE_TOPIC, TRACKING_ERROR_TOPIC

REPLAY = 'robot_control.nodes.bag_replay'
#: Deep enough that the test side never drops what a replay sends.
DEEP = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000, reliability=ReliabilityPolicy.RELIABLE,
                  durability=DurabilityPolicy.VOLATILE)
PLAY_TIMEOUT = 60.0
#: The lockstep bag holds a state every 2.5-4 ms of log time; a fifth of its speed gives a
#: starved controller room (a 100 ms stall was seen at half speed on this 2-core machine).
STATE_RATE = 0.2


@pytest.fixture(scope='module')
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A lockstep run of the lecture's fast case with model error, recorded by the stack."""
    from robot_control.launch.runner import RunOptions, run
    bag = tmp_path_factory.mktemp('recorded') / 'lockstep'
    summary = run(RunOptions(config=CONFIG, law='computed_torque', case='fast', mode='lockstep', bag=bag,
                             mass_error=0.1, com_error=0.05, compare_offline=False))
    topics = summary['messages']['topics']
    # what the replays use must be whole (not /clock: a lost one is the recorder's business)
    assert all(topics[t]['published'] == topics[t]['recorded']
               for t in (STATE_TOPIC, COMMAND_TOPIC, SETPOINT_TOPIC)), topics
    return bag


def bag_messages(bag: Path, topic: str) -> list:
    with BagReader(bag) as reader:
        return list(reader.messages(topic))


def state_window(bag: Path, first: int, last: int) -> tuple[str, str, list[int]]:
    """``start_offset``/``duration`` parameters that select exactly states ``first..last``.

    Indices, not seconds: a lockstep bag's length in log time is however fast the run went
    (1.0 to 1.6 s measured here for its 401 states). The bounds fall midway between states.
    """
    with BagReader(bag) as reader:
        start = reader.start_time_ns
        logs = [m.log_time_ns for m in reader.messages(STATE_TOPIC)]
    assert 0 < first <= last < len(logs) - 1
    assert logs[first - 1] < logs[first] and logs[last] < logs[last + 1], 'states share a log time'
    lo = (logs[first - 1] + logs[first]) // 2
    hi = (logs[last] + logs[last + 1]) // 2
    return f'start_offset:={(lo - start) / 1e9:.9f}', f'duration:={(hi - lo) / 1e9:.9f}', logs[first:last + 1]


def play(launch: Launcher, name: str, bag: Path, *params: str) -> NodeProcess:
    """Start the replay node; ``params`` are ``name:=value`` strings.

    ``delay:=1.0`` unless given: the replay sees our subscriptions matched before they have
    matched it, and a volatile reader drops what comes before.
    """
    if not any(p.startswith('delay:=') for p in params):
        params += ('delay:=1.0',)
    args = ['-p', f'bag_path:={bag}']
    for p in params:
        args += ['-p', p]
    return launch.start(name, REPLAY, *args, params=())


def cli_play(bag: Path, *flags: str, timeout: float = PLAY_TIMEOUT) -> subprocess.CompletedProcess:
    """``robot-control bag play``, with ``--delay 1.0`` unless given (see :func:`play`)."""
    if '--delay' not in flags:
        flags += ('--delay', '1.0')
    return subprocess.run([sys.executable, '-m', 'robot_control.cli.main', 'bag', 'play', str(bag), *flags],
                          env=CHILD_ENV, cwd=REPO, capture_output=True, text=True, timeout=timeout)


def test_replayed_states_and_setpoints_give_the_recorded_commands(recorded: Path, launch: Launcher,
                                                                   ros: TestNode, tmp_path: Path) -> None:
    recorded_cmds = [np.array(deserialize_message(m.data, Float64MultiArray).data)
                     for m in bag_messages(recorded, COMMAND_TOPIC)]
    state_stamps = [stamp_ns(deserialize_message(m.data, JointState).header.stamp)
                    for m in bag_messages(recorded, STATE_TOPIC)]
    n_states = len(state_stamps)
    assert len(recorded_cmds) == n_states == 401
    recorded_by_stamp = dict(zip(state_stamps, recorded_cmds, strict=True))

    cmds = ros.collect(Float64MultiArray, COMMAND_TOPIC, DEEP)
    errs = ros.collect(JointState, TRACKING_ERROR_TOPIC, DEEP)
    seen = ros.collect(JointState, STATE_TOPIC, DEEP)  # tells a lost state from a dropped one
    ctl_stats = tmp_path / 'controller.json'
    ctl = launch.start('controller', CONTROLLER, '-p', 'controller.model_error.mass:=0.1',
                       '-p', 'controller.model_error.com:=0.05', '-p', 'wait_for_subscribers:=1',
                       '-p', f'stats_file:={ctl_stats}')
    ctl.wait_log('law computed_torque')
    wait_until(lambda: ros.node.count_publishers(COMMAND_TOPIC) >= 1, START_TIMEOUT, 'the command publisher')

    # setpoints first (the recorder got them after the first states), through the CLI
    done = cli_play(recorded, '--topics', SETPOINT_TOPIC, '--rate', '20', '--wait-for-subscribers', '1')
    assert done.returncode == 0, done.stderr
    assert cmds.msgs == [], 'a command without any state'

    stats = tmp_path / 'replay.json'
    # 2 subscribers: the controller's and this test's own `seen`, which alone must not start it
    states = play(launch, 'replay_states', recorded, f'topics:={STATE_TOPIC}', f'rate:={STATE_RATE}',
                  'wait_for_subscribers:=2', f'stats_file:={stats}')
    assert states.wait(PLAY_TIMEOUT) == 0, states.tail()
    try:
        cmds.wait_count(n_states, 30.0, 'replayed commands')
    except AssertionError:
        pass   # judged below, against what reached the controller
    time.sleep(0.5)  # nothing extra may come
    ctl.stop()
    answered = json.loads(ctl_stats.read_text())
    got = {command_stamp(m): np.array(m.data) for m in cmds.msgs}
    missing = sorted(set(recorded_by_stamp) - set(got))
    note = (f'test saw {len(seen)} states; {len(cmds)} commands, {len(errs)} tracking errors; no command '
            f'for {len(missing)} states stamped {missing[:10]} ns; controller stats {answered}')
    # every state that reached the controller was answered, once. A controller descheduled for 285 ms
    # (Q18, beside the suite's workers) once never received 18 states in a row that the test node got:
    # DDS lost them on the way, not the controller; more than 5 % lost fails
    assert len(cmds) == answered['states'] == answered['commands'], note
    assert len(missing) <= n_states // 20, note
    diff = max(float(np.max(np.abs(c - recorded_by_stamp[ns]))) for ns, c in got.items())
    assert diff <= 1e-9, f'replayed commands differ from the recorded ones by up to {diff:g}'
    assert json.loads(stats.read_text())['topics'] == {STATE_TOPIC: n_states}


@pytest.mark.parametrize('rate', [1.0, 2.0])
def test_replay_keeps_recorded_timing_of_a_slice(recorded: Path, launch: Launcher, ros: TestNode,
                                                 rate: float) -> None:
    offset, duration, logs = state_window(recorded, 100, 300)
    out = '/replay/joint_states'
    col = ros.collect(JointState, out, DEEP, with_info=True)
    proc = play(launch, f'replay_rate_{rate:g}', recorded, f'topics:={STATE_TOPIC}',
                f'remap:={STATE_TOPIC}:={out}',
                f'rate:={rate}', offset, duration, 'wait_for_subscribers:=1')
    assert proc.wait(PLAY_TIMEOUT) == 0, proc.tail()
    col.wait_count(len(logs), 10.0, 'the slice')
    time.sleep(0.3)
    assert len(col) == len(logs)
    # when the player sent each one (its source timestamps): the pacing under test, without the
    # delays of this test process's own thread on a loaded machine (0.11 s seen in a full run)
    arrivals = np.array([i['source_timestamp'] for i in col.infos]) / 1e9
    recorded_rel = (np.array(logs) - logs[0]) / 1e9 / rate
    replay_rel = arrivals - arrivals[0]
    # robust to a stalled stretch of deliveries (a burst after it would tilt a least-squares
    # fit: 0.76x seen once under CI load): the playback speed from the medians of the two
    # halves, and every arrival's offset from the median offset
    h = len(recorded_rel) // 2
    slope = float((np.median(replay_rel[h:]) - np.median(replay_rel[:h]))
                  / (np.median(recorded_rel[h:]) - np.median(recorded_rel[:h])))
    # paced, not as fast as it can: a replay that ignored the recorded timing would deliver the
    # 1 s slice in one burst (slope near 0). The bounds leave room for a loaded machine, where
    # late deliveries in the first half lower the slope (0.80x beside two CPU hogs).
    assert 0.5 <= slope <= 2.0, f'replayed at {slope:.2f}x the recorded timing at rate {rate}'
    off = (replay_rel - recorded_rel) - float(np.median(replay_rel - recorded_rel))
    assert float(np.percentile(np.abs(off), 90)) < 0.1, \
        f'arrivals off their recorded times: {np.sort(np.abs(off))[-5:]}'
    assert float(np.max(np.abs(off))) < 1.0, \
        f'a message arrived {np.max(np.abs(off)) * 1e3:.0f} ms off its time'


def test_clock_follows_log_times_and_recorded_clock_is_skipped(recorded: Path, launch: Launcher,
                                                               ros: TestNode) -> None:
    offset, duration, logs = state_window(recorded, 150, 250)
    states = ros.collect(JointState, STATE_TOPIC, DEEP)
    clocks = ros.collect(Clock, '/clock', DEEP)
    # all topics: the recorded /clock would be played too without --clock
    proc = play(launch, 'replay_clock', recorded, 'clock:=true', offset, duration,
                f'topics:=[{json.dumps(STATE_TOPIC)}, "/clock"]', 'wait_for_subscribers:=1')
    assert proc.wait(PLAY_TIMEOUT) == 0, proc.tail()
    states.wait_count(len(logs), 10.0)
    time.sleep(0.3)
    assert len(states) == len(logs)
    got = [stamp_ns(c.clock) for c in clocks.msgs]
    assert got == logs, 'one /clock per played message, at its log time, and no recorded /clock'


def test_loop_replays_until_stopped(recorded: Path, launch: Launcher, ros: TestNode) -> None:
    offset, duration, _ = state_window(recorded, 300, 320)
    stamps = [stamp_ns(deserialize_message(m.data, JointState).header.stamp)
              for m in bag_messages(recorded, STATE_TOPIC)[300:321]]
    col = ros.collect(JointState, STATE_TOPIC, DEEP)
    proc = play(launch, 'replay_loop', recorded, 'loop:=true', offset, duration,
                f'topics:={STATE_TOPIC}', 'wait_for_subscribers:=1', 'rate:=2.0')
    col.wait_count(3 * len(stamps), 20.0, 'three loops')
    assert proc.running(), 'the looping replay ended by itself'
    assert proc.stop(signal.SIGINT) == 0
    got = [stamp_ns(m.header.stamp) for m in col.msgs]
    assert got[:3 * len(stamps)] == stamps * 3


def test_replays_a_bag_written_by_rosbags(launch: Launcher, ros: TestNode, tmp_path: Path) -> None:
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    String_ = store.types['std_msgs/msg/String']
    JS = store.types['sensor_msgs/msg/JointState']
    Header = store.types['std_msgs/msg/Header']
    Stamp = store.types['builtin_interfaces/msg/Time']
    bag = tmp_path / 'rosbags_bag'
    never = QosTime(sec=0, nsec=0)
    latched = Qos(history=QosHistory.KEEP_LAST, depth=5, reliability=QosReliability.RELIABLE,
                  durability=QosDurability.TRANSIENT_LOCAL, deadline=never, lifespan=never,
                  liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=never,
                  avoid_ros_namespace_conventions=False)
    t0 = 1_700_000_000_000_000_000
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        chat = w.add_connection('/chatter', 'std_msgs/msg/String', typestore=store,
                                offered_qos_profiles=[latched])
        js = w.add_connection('/rb/joint_states', 'sensor_msgs/msg/JointState', typestore=store)
        for i in range(20):
            w.write(chat, t0 + i * 10_000_000,
                    store.serialize_cdr(String_(data=f'hello {i}'), 'std_msgs/msg/String'))
            msg = JS(header=Header(stamp=Stamp(sec=i, nanosec=7), frame_id='base'), name=['a', 'b'],
                     position=np.array([0.5 * i, -1.0]), velocity=np.array([], float),
                     effort=np.array([], float))
            w.write(js, t0 + i * 10_000_000 + 5_000_000,
                    store.serialize_cdr(msg, 'sensor_msgs/msg/JointState'))
    texts = ros.collect(String, '/chatter', QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                                                       durability=DurabilityPolicy.TRANSIENT_LOCAL))
    states = ros.collect(JointState, '/rb/joint_states', DEEP)
    done = cli_play(bag, '--wait-for-subscribers', '1')
    assert done.returncode == 0, done.stderr
    texts.wait_count(20, 10.0)
    states.wait_count(20, 10.0)
    assert [m.data for m in texts.msgs] == [f'hello {i}' for i in range(20)]
    assert [list(m.position) for m in states.msgs] == [[0.5 * i, -1.0] for i in range(20)]
    assert [(m.header.stamp.sec, m.header.stamp.nanosec) for m in states.msgs] == [(i, 7) for i in range(20)]


def test_replays_a_recording_that_was_killed(recorded: Path, launch: Launcher, ros: TestNode,
                                             tmp_path: Path) -> None:
    """No summary and no metadata.yaml: what the recorder leaves after a SIGKILL."""
    mcap = next(recorded.glob('*.mcap'))
    killed = tmp_path / 'killed'
    killed.mkdir()
    data = mcap.read_bytes()
    (killed / mcap.name).write_bytes(data[:int(len(data) * 0.6)])
    with BagReader(killed) as reader:
        assert not reader.indexed
        expected = [m.data for m in reader.messages(STATE_TOPIC)]
    assert 0 < len(expected) < 401
    col = ros.collect(JointState, STATE_TOPIC, DEEP)
    proc = play(launch, 'replay_killed', killed, f'topics:={STATE_TOPIC}', 'rate:=4.0',
                'wait_for_subscribers:=1')
    assert proc.wait(PLAY_TIMEOUT) == 0, proc.tail()
    col.wait_count(len(expected), 10.0)
    time.sleep(0.3)
    want = [deserialize_message(d, JointState) for d in expected]
    assert [(stamp_ns(m.header.stamp), list(m.position)) for m in col.msgs] == \
        [(stamp_ns(m.header.stamp), list(m.position)) for m in want]


def test_wait_for_subscribers_is_bounded(recorded: Path, launch: Launcher) -> None:
    proc = play(launch, 'replay_nobody', recorded, f'topics:={STATE_TOPIC}',
                f'remap:={STATE_TOPIC}:=/nobody/listens', 'wait_for_subscribers:=1', 'wait_timeout:=1.0')
    assert proc.wait(PLAY_TIMEOUT) == 1
    assert proc.lines('no 1 subscriber(s) within 1 s on /nobody/listens'), proc.tail()


@pytest.mark.parametrize('params, reason', [
    (['rate:=0.0'], 'rate: must be > 0'),
    ([f'topics:={SETPOINT_TOPIC},/nope'], 'topics: /nope not in the bag'),
    (['remap:=/joint_states'], "remap: expected 'old:=new'"),
    (['start_offset:=100.0'], 'start_offset: 100.0 s is past the end of the bag'),
])
def test_invalid_parameters_exit_2_naming_them(recorded: Path, launch: Launcher, params: list[str],
                                               reason: str) -> None:
    proc = play(launch, 'replay_invalid', recorded, *params)
    assert proc.wait(PLAY_TIMEOUT) == 2
    fatal = proc.lines('invalid parameter')
    assert len(fatal) == 1 and reason in fatal[0], proc.tail()
    assert 'Traceback' not in proc.output()


def test_not_a_bag_exits_2(launch: Launcher, tmp_path: Path) -> None:
    junk = tmp_path / 'junk.mcap'
    junk.write_bytes(b'not an mcap file at all')
    proc = launch.start('replay_junk', REPLAY, '-p', f'bag_path:={junk}', params=())
    assert proc.wait(PLAY_TIMEOUT) == 2
    assert proc.lines('not an MCAP file'), proc.tail()
    assert 'Traceback' not in proc.output()

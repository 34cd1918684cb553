"""Hostile stamps against the real nodes: far-future states and setpoints, huge name lists."""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from support.stack import CONTROLLER, START_TIMEOUT, TRAJECTORY, Launcher, TestNode, wait_until
from trajectory_msgs.msg import JointTrajectory

from robot_control.core.trajectory import Setpoint
from robot_control.ros.messages import ns_stamp, setpoint_msg, setpoint_points
from robot_control.ros.names import (
    COMMAND_QOS,
    COMMAND_TOPIC,
    SETPOINT_QOS,
    SETPOINT_TOPIC,
    STATE_QOS,
    STATE_TOPIC,
)

JOINTS = ['joint1', 'joint2']
T0 = 10_000_000_000
PERIOD = 5_000_000
FAR = (2**31 - 1) * 1_000_000_000


def state(ns: int, names=JOINTS) -> JointState:
    m = JointState()
    m.header.stamp = ns_stamp(ns)
    m.name = list(names)
    m.position, m.velocity = [0.1] * len(names), [0.0] * len(names)
    return m


def test_far_future_state_does_not_run_the_trajectory_stream_away(launch: Launcher, ros: TestNode,
                                                                   tmp_path: Path) -> None:
    stats = tmp_path / 'traj.json'
    sps = ros.collect(JointTrajectory, SETPOINT_TOPIC, SETPOINT_QOS)
    pub = ros.publisher(JointState, STATE_TOPIC, STATE_QOS)
    traj = launch.start('trajectory_publisher', TRAJECTORY, '-p', 'case:=fast', '-p', f'stats_file:={stats}')
    wait_until(lambda: pub.get_subscription_count() >= 1, START_TIMEOUT, 'the trajectory publisher')
    for k in range(20):
        pub.publish(state(T0 + k * PERIOD))
        time.sleep(0.005)
    # judged before the next states are sent: a starved node takes its queue newest first and
    # never reads a far-future state that a valid newer one follows
    pub.publish(state(FAR))
    traj.wait_log('ignored: before the start', 10.0)
    for k in range(20, 40):
        pub.publish(state(T0 + k * PERIOD))
        time.sleep(0.005)
    time.sleep(1.0)
    stamps = [ns for m in sps.msgs for ns, _ in setpoint_points(m)]
    assert stamps and max(stamps) <= T0 + 40 * PERIOD + int(0.3e9), max(stamps) / 1e9
    assert len(stamps) < 200, len(stamps)
    # a state 9 s ahead is within the plausible window: the stream jumps to it, it does not
    # stream the 1800 setpoints in between (more than the writer keeps)
    n = len(stamps)
    pub.publish(state(T0 + 40 * PERIOD + 9_000_000_000))
    sps.wait(lambda m: m and setpoint_points(m[-1])[-1][0] >= T0 + 40 * PERIOD + 9_000_000_000, 10.0,
             'the stream at the jump')
    time.sleep(0.5)
    streamed = sum(len(m.points) for m in sps.msgs) - n
    assert streamed < 100, streamed
    traj.stop()
    s = json.loads(stats.read_text())
    assert s['implausible_states'] == 1 and s['skipped_setpoints'] >= 1700, s


def test_far_future_setpoint_is_dropped_and_staleness_still_reported(launch: Launcher, ros: TestNode,
                                                                      tmp_path: Path) -> None:
    stats = tmp_path / 'ctl.json'
    cmds = ros.collect(Float64MultiArray, COMMAND_TOPIC, COMMAND_QOS)
    sp_pub = ros.publisher(JointTrajectory, SETPOINT_TOPIC, SETPOINT_QOS)
    st_pub = ros.publisher(JointState, STATE_TOPIC, STATE_QOS)
    ctl = launch.start('computed_torque_controller', CONTROLLER, '-p', 'wait_for_subscribers:=1',
                       '-p', f'stats_file:={stats}')
    wait_until(lambda: sp_pub.get_subscription_count() >= 1 and st_pub.get_subscription_count() >= 1
               and ros.node.count_publishers(COMMAND_TOPIC) >= 1, START_TIMEOUT, 'the controller')
    hold = Setpoint(0.0, np.array([0.1, 0.1]), np.zeros(2), np.zeros(2))
    for k in range(100):
        sp_pub.publish(setpoint_msg(T0 + k * PERIOD, JOINTS, hold))
    sp_pub.publish(setpoint_msg(FAR, JOINTS, hold))    # before any state: taken, then dropped
    time.sleep(0.5)
    st_pub.publish(state(T0))
    cmds.wait_count(1, 10.0, 'a command for the first state')
    st_pub.publish(state(T0 + 700_000_000))            # after the real setpoints end: stale
    ctl.wait_log('setpoints are stale', 10.0)
    sp_pub.publish(setpoint_msg(FAR + PERIOD, JOINTS, hold))  # after a state: refused outright
    ctl.wait_log('dropped: more than max_setpoint_ahead', 10.0)
    st_pub.publish(state(FAR))                          # a state decades ahead: no command
    ctl.wait_log('more than max_setpoint_ahead after the newest state', 10.0)
    time.sleep(0.3)
    assert len(cmds) == 1
    # a fake setpoint within max_setpoint_ahead (5 s on), then the stream stops: the controller
    # does not chase it across the hole (interpolated, it would command towards it for 5 s)
    n_stale = len(ctl.lines('setpoints are stale'))
    sp_pub.publish(setpoint_msg(T0 + 800_000_000, JOINTS, hold))
    sp_pub.publish(setpoint_msg(T0 + 5_800_000_000, JOINTS, Setpoint(5.8, np.array([2.0, -2.0]), np.zeros(2),
                                                                        np.zeros(2))))
    time.sleep(0.3)
    st_pub.publish(state(T0 + 800_000_000))            # the real setpoint: answered
    cmds.wait_count(2, 10.0, 'a command for the state at the last real setpoint')
    time.sleep(1.2)                                    # past the stale line's throttle (1 s)
    st_pub.publish(state(T0 + 1_000_000_000))          # 0.2 s into the hole: stale, no command
    ctl.wait_log('setpoints are stale', 10.0, count=n_stale + 1)
    assert 'newest before it 10.800 s' in ctl.lines('setpoints are stale')[-1]
    time.sleep(0.3)
    assert len(cmds) == 2
    ctl.stop()
    s = json.loads(stats.read_text())
    assert s['implausible_setpoints'] == 2 and s['implausible_states'] == 1, s
    assert s['stale'] >= 2, s


def test_a_huge_name_list_is_rejected_cheaply_with_a_short_line(launch: Launcher, ros: TestNode) -> None:
    pub = ros.publisher(JointState, STATE_TOPIC, STATE_QOS)
    ctl = launch.start('computed_torque_controller', CONTROLLER, '-p', 'wait_for_subscribers:=0')
    wait_until(lambda: pub.get_subscription_count() >= 1, START_TIMEOUT, 'the controller')
    pub.publish(state(T0, [f'j{i}' for i in range(100_000)]))
    line = ctl.wait_log('JointState rejected', 20.0)[0]
    assert '100000 joint names for 2 joints' in line and len(line) < 300, line[:300]

"""use_sim_time: the nodes read /clock through rclpy's time source, and their warnings about
messages are throttled in that time (robot_control/ros/logs.py)."""
from __future__ import annotations

import time

from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from support.stack import CONTROLLER, START_TIMEOUT, Launcher, TestNode, wait_until

from robot_control.ros.messages import ns_stamp
from robot_control.ros.names import CLOCK_QOS, STATE_QOS

N_BAD = 5


def _bad_state(ns: int) -> JointState:
    m = JointState()
    m.header.stamp = ns_stamp(ns)
    m.name, m.position, m.velocity = ['elbow', 'wrist'], [0.0, 0.0], [0.0, 0.0]  # not the controller's joints
    return m


def _send_bad_states(launch: Launcher, ros: TestNode, ns: str, *extra: str) -> int:
    """N_BAD rejected states, /clock 2 s further at each: within about 0.3 s of wall time (after
    the first) without sim time; under it, each state 0.3 s after its clock."""
    ctl = launch.start('computed_torque_controller', CONTROLLER, '-r', f'__ns:={ns}', *extra)
    clock = ros.publisher(Clock, f'{ns}/clock', CLOCK_QOS)
    states = ros.publisher(JointState, f'{ns}/joint_states', STATE_QOS)
    sim = '-p' in extra
    wait_until(lambda: states.get_subscription_count() >= 1
               and (not sim or clock.get_subscription_count() >= 1),
               START_TIMEOUT, 'the controller to subscribe')
    t0 = 100_000_000_000
    for i in range(N_BAD):
        clock.publish(Clock(clock=ns_stamp(t0 + i * 2_000_000_000)))
        # under sim time the clock must be taken before the state (two topics, no order between
        # them, so leave a wide margin); without it, all within 0.3 s of wall time
        time.sleep(0.3 if sim else 0.03)
        states.publish(_bad_state(t0 + i * 2_000_000_000))
        if i == 0:  # the controller is up and taking messages as they come
            ctl.wait_log('JointState rejected', START_TIMEOUT)
        elif sim:   # each line is in before the next clock
            ctl.wait_log('JointState rejected', 10.0, count=i + 1)
        time.sleep(0.03)
    time.sleep(0.5)
    assert ctl.stop() == 0, ctl.tail()
    return len(ctl.lines('JointState rejected'))


def test_warnings_are_throttled_in_sim_time_under_use_sim_time(launch: Launcher, ros: TestNode) -> None:
    # 2 s of sim time between the bad states: each one is worth its own line
    assert _send_bad_states(launch, ros, '/simt', '-p', 'use_sim_time:=true', '-r',
                            '/clock:=/simt/clock') == N_BAD


def test_warnings_are_throttled_in_wall_time_without_it(launch: Launcher, ros: TestNode) -> None:
    # the same states inside 0.3 s of wall time: one line, the rest held back (and counted)
    assert _send_bad_states(launch, ros, '/wallt') == 1

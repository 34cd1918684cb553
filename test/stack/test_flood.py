"""A flood of malformed JointStates on the controller's state topic (issue 9, item 3), real nodes.

The test node floods the controller with garbage (wrong names, wrong lengths, NaN) from a
thread while it sends valid states one at a time: each valid state must still get its
command, and the garbage is counted as rejected. A huge JointState (10^6 names, about 16 MB)
is rejected from its size and name count, before it is deserialised, with one short line. No timing asserts:
the waits are bounds.
"""
from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path

import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from support.stack import CONTROLLER, START_TIMEOUT, Launcher, TestNode, wait_until
from trajectory_msgs.msg import JointTrajectory

from robot_control.core.trajectory import Setpoint
from robot_control.params.schema import default
from robot_control.ros.messages import ns_stamp, setpoint_msg, stamp_ns
from robot_control.ros.names import (
    COMMAND_QOS,
    COMMAND_TOPIC,
    SETPOINT_QOS,
    SETPOINT_TOPIC,
    STATE_QOS,
    STATE_TOPIC,
    TRACKING_ERROR_TOPIC,
)

JOINTS = ['joint1', 'joint2']
T0 = 10_000_000_000
PERIOD = 5_000_000
N_SETPOINTS = 200
N_VALID = 40
REPLY_TIMEOUT = 20.0


def state(ns: int, names: list[str], position: list[float], velocity: list[float]) -> JointState:
    m = JointState(name=names, position=position, velocity=velocity)
    m.header.stamp = ns_stamp(ns)
    return m


def garbage(ns: int) -> list[JointState]:
    """Malformed states, each at a stamp of the run, so only their content tells them apart."""
    return [state(ns, ['a', 'b'], [0.1, 0.2], [0.0, 0.0]), state(ns, JOINTS, [0.1, 0.2, 0.3], [0.0, 0.0]),
            state(ns, JOINTS, [math.nan, 0.2], [0.0, 0.0]),
            state(ns, JOINTS + ['joint3'], [0.1] * 3, [0.0] * 3),
            state(ns, JOINTS, [0.1, 0.2], [0.0, math.inf]),
            state(ns, ['joint1', 'joint1'], [0.1, 0.2], [0.0, 0.0])]


class Flooder:
    """Publishes malformed states from a thread as fast as it can, until stopped."""

    def __init__(self, pub: object) -> None:
        self.pub, self.sent, self._stop = pub, 0, threading.Event()
        self.msgs = garbage(T0 + PERIOD // 2)
        self.thread = threading.Thread(target=self._run, name='flooder', daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            for m in self.msgs:
                self.pub.publish(m)  # type: ignore[attr-defined]
            self.sent += len(self.msgs)
            time.sleep(0.001)

    def __enter__(self) -> Flooder:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self.thread.join(10.0)


def test_controller_answers_every_valid_state_through_a_flood(launch: Launcher, ros: TestNode,
                                                              tmp_path: Path) -> None:
    stats = tmp_path / 'ctl.json'
    sp_pub = ros.publisher(JointTrajectory, SETPOINT_TOPIC, SETPOINT_QOS)
    st_pub = ros.publisher(JointState, STATE_TOPIC, STATE_QOS)
    flood_pub = ros.publisher(JointState, STATE_TOPIC, STATE_QOS)
    errs = ros.collect(JointState, TRACKING_ERROR_TOPIC, STATE_QOS)
    ros.collect(Float64MultiArray, COMMAND_TOPIC, COMMAND_QOS)
    ctl = launch.start('computed_torque_controller', CONTROLLER, '-p', 'wait_for_subscribers:=1',
                       '-p', f'stats_file:={stats}')
    wait_until(lambda: st_pub.get_subscription_count() >= 1 and sp_pub.get_subscription_count() >= 1
               and ros.node.count_publishers(COMMAND_TOPIC) >= 1, START_TIMEOUT, 'the controller')
    for k in range(N_SETPOINTS):
        sp = Setpoint(0.0, np.array([0.3 + 1e-3 * k, 1.2]), np.array([0.1, -0.2]), np.zeros(2))
        sp_pub.publish(setpoint_msg(T0 + k * PERIOD, JOINTS, sp))
    last = T0 + (N_SETPOINTS - 1) * PERIOD  # answered once every setpoint is in
    st_pub.publish(state(last, JOINTS, [0.3, 1.2], [0.1, -0.2]))
    errs.wait(lambda m: any(stamp_ns(e.header.stamp) == last for e in m), START_TIMEOUT, 'the first reply')

    answered: list[int] = []
    with Flooder(flood_pub) as flood:
        wait_until(lambda: flood.sent > 1000, REPLY_TIMEOUT, 'the flood to start')
        for k in range(N_VALID):
            ns = T0 + k * PERIOD
            st_pub.publish(state(ns, JOINTS, [0.3 + 1e-3 * k, 1.2], [0.1, -0.2]))
            # errs.wait runs the lambda before this iteration ends, so it sees this iteration's ns
            errs.wait(lambda m: any(stamp_ns(e.header.stamp) == ns for e in m),  # noqa: B023
                      REPLY_TIMEOUT, f'the reply to valid state {k} during the flood')
            answered.append(ns)
        sent = flood.sent
    assert len(answered) == N_VALID
    assert not [e for e in errs.msgs if stamp_ns(e.header.stamp) == T0 + PERIOD // 2], 'garbage got a command'

    # the huge one, once the flood's warnings are out of the throttle window: one short line
    time.sleep(default('warning_period') + 0.3)
    n = 1_000_000
    huge = JointState(name=[f'j{i}' for i in range(n)])
    huge.header.stamp = ns_stamp(T0)
    st_pub.publish(huge)
    lines = ctl.wait_log(f'{n} joint names for 2 joints', REPLY_TIMEOUT)
    assert len(lines) == 1 and len(lines[0]) < 2100, lines[0][:300]
    assert 'JointState rejected, no command sent' in lines[0], lines[0][:300]
    assert ctl.stop() == 0, ctl.tail()
    assert max(len(ln) for ln in ctl.output().splitlines()) < 2100
    s = json.loads(stats.read_text())
    assert s['commands'] == 1 + N_VALID, s
    # every malformed state that reached the controller is counted (a reliable keep-last writer may drop some)
    assert 1000 < s['rejected_states'] <= sent + 1, (s['rejected_states'], sent)

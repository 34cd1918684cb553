"""Goals cannot starve or shake the setpoint stream: a 100 000-point goal and a 200/s flood, in lockstep.

Before the goal rate and size bounds (robot_control/nodes/trajectory_publisher.py), the 100 000-point
goal took 3.3 s to accept, and the plant took 540 safe steps meanwhile (peak 876 N m); 200 goals/s
gave 80 commands at the 1000 N m limit. Here both leave the plant with no safe and no saturated step.
"""
from __future__ import annotations

import json
import signal
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from support.stack import (
    CONTROLLER,
    PLANT,
    START_TIMEOUT,
    TRAJECTORY,
    Launcher,
    TestNode,
    class_rig,
    wait_until,
)
from trajectory_msgs.msg import JointTrajectory

from robot_control.nodes.trajectory_publisher import GOAL_STATUS_QOS
from robot_control.ros.messages import goal_event, stamp_ns
from robot_control.ros.names import STATE_QOS, STATE_TOPIC
from robot_control.testing import goal_msg

JOINTS = ['joint1', 'joint2']
GOAL_TOPIC = '/trajectory_publisher/joint_trajectory'
STATUS_TOPIC = '/trajectory_publisher/goal_status'
PUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)   # `ros2 topic pub`'s
RUN_WAIT = 120.0


class FloodRig:
    def __init__(self, launcher: Launcher, node: TestNode, stats: Path) -> None:
        self.dir = stats.parent
        self.states = node.collect(JointState, STATE_TOPIC, STATE_QOS)
        self.status = node.collect(DiagnosticStatus, STATUS_TOPIC, GOAL_STATUS_QOS)
        self.goal_pub = node.publisher(JointTrajectory, GOAL_TOPIC, PUB_QOS)
        law = ['-p', 'controller.law:=feedforward']
        self.plant = launcher.start(
            'sim_plant', PLANT, '-p', 'plant.timing:=lockstep', '-p', 'plant.command_timeout:=5.0',
            '-p', 'case:=fast', '-p', 'wait_for_subscribers:=3',
            '-p', f'stats_file:={self.dir / "plant.json"}',
            '-p', 'wait_for_ready:=[/computed_torque_controller/ready, /trajectory_publisher/ready]')
        self.traj = launcher.start('trajectory_publisher', TRAJECTORY, '-p', 'case:=fast', *law,
                                   '-p', 'announce_ready:=true', '-p', 'wait_for_setpoint_subscribers:=1',
                                   '-p', f'stats_file:={self.dir / "traj.json"}')
        self.ctl = launcher.start('computed_torque_controller', CONTROLLER, *law,
                                  '-p', 'announce_ready:=true', '-p', 'wait_for_subscribers:=1',
                                  '-p', f'stats_file:={self.dir / "ctl.json"}')
        wait_until(lambda: self.goal_pub.get_subscription_count() >= 1, START_TIMEOUT,
                   'the goal subscription')
        self.states.wait_count(1, START_TIMEOUT, 'the first state')

    def newest(self) -> int:
        return stamp_ns(self.states.msgs[-1].header.stamp)

    def wait_state(self, ns: int) -> None:
        self.states.wait(lambda m: m and stamp_ns(m[-1].header.stamp) >= ns, RUN_WAIT, f'state t >= {ns}')

    def plant_stats(self) -> dict:
        self.plant.stop(signal.SIGINT)
        return json.loads((self.dir / 'plant.json').read_text())


@pytest.fixture(scope='class')
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[FloodRig]:
    yield from class_rig(tmp_path_factory, 'flood_rig', FloodRig)


class TestGoalFlood:
    def test_a_100000_point_goal_does_not_starve_the_stream(self, rig: FloodRig) -> None:
        rig.wait_state(2_300_000_000)   # the built-in case (2 s) is over
        q0 = np.asarray(rig.states.msgs[-1].position)
        ts = np.linspace(0.01, 1000.0, 100_000)   # a slow path: 0.05 rad over 1000 s
        pts = [(float(t), q0 + 0.05 * np.sin(np.pi * t / 2000.0), None, None) for t in ts]
        msg = goal_msg(JOINTS, pts)
        n = len(rig.status.msgs)
        t = time.monotonic()
        rig.goal_pub.publish(msg)
        rig.status.wait_count(n + 1, 60.0, 'the goal\'s answer')
        answer = rig.status.msgs[n]
        print(f'answered after {time.monotonic() - t:.3f} s (wall): {goal_event(answer)} {answer.message}')
        rig.wait_state(rig.newest() + 2_000_000_000)

    def test_200_goals_in_a_second_are_rate_limited(self, rig: FloodRig) -> None:
        q0 = np.asarray(rig.states.msgs[-1].position)
        n = len(rig.status.msgs)
        t_first = rig.newest()
        t = time.monotonic()
        for i in range(200):
            d = 0.05 if i % 2 else -0.05    # a small step to and fro, 0.5 s each, from rest
            rig.goal_pub.publish(goal_msg(JOINTS, [(0.5, q0 + [d, -d], [0.0, 0.0], [0.0, 0.0])]))
            time.sleep(max(0.0, t + (i + 1) * 0.005 - time.monotonic()))
        wall = time.monotonic() - t
        # every goal is answered, but under load a reader may lose some of a burst of events
        # (depth 10, as JTC's; L24 saw 86 of 200 beside two hogs): wait for 200, or for the count
        # to stand still for 3 s. Half of them are plenty to see the limiter refuse most.
        def answered() -> int:
            return sum(goal_event(x)[1] in ('accepted', 'rejected') for x in rig.status.msgs[n:])
        deadline, last, since = time.monotonic() + 60.0, -1, time.monotonic()
        while answered() < 200 and time.monotonic() < deadline:
            if answered() != last:
                last, since = answered(), time.monotonic()
            elif time.monotonic() - since > 3.0:
                break
            time.sleep(0.1)
        assert answered() >= 50, f'only {answered()} of 200 goals answered'
        t_last = rig.newest()
        answers = [goal_event(x)[1] for x in rig.status.msgs[n:]]
        accepted = answers.count('accepted')
        span = (t_last - t_first) / 1e9
        print(f'200 goals in {wall:.3f} s wall, {span:.3f} s of state time: {accepted} accepted, '
              f'{answers.count("rejected")} rejected')
        assert answers.count('accepted') + answers.count('rejected') <= 200
        assert 1 <= accepted <= span / 0.1 + 1, (accepted, span)   # the rate rule, however many were seen
        assert answers.count('rejected') >= 30, answers
        rig.wait_state(rig.newest() + 1_000_000_000)

    def test_no_safe_or_saturated_step(self, rig: FloodRig) -> None:
        s = rig.plant_stats()
        print({k: s[k] for k in ('states', 'safe_steps', 'saturated_steps', 'late_steps')})
        assert s['safe_steps'] == 0 and s['saturated_steps'] == 0, s

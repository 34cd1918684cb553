"""Trajectory goals on the trajectory publisher's `~/joint_trajectory`, with real nodes over DDS.

A lockstep plant, the controller (feed-forward law, exact model) and the trajectory publisher
run as processes behind the ready barrier; the test node sends goals as `ros2 topic pub`
would (reliable, volatile, depth 10), records states, setpoints and tracking errors, and
computes the expected setpoints with the core (Plan, JointSpline) from the same messages.
Lockstep without use_sim_time: stamps are sim time, log throttling is wall time.
"""
from __future__ import annotations

import json
import math
import re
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
    CONFIG,
    CONTROLLER,
    PLANT,
    START_TIMEOUT,
    TRAJECTORY,
    Launcher,
    TestNode,
    class_rig,
    wait_until,
)
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from robot_control.core.joint_trajectory import JointSpline, Plan
from robot_control.core.trajectory import TrajectoryClock
from robot_control.launch.runner import CLEAN_EXITS
from robot_control.nodes.trajectory_publisher import GOAL_STATUS_QOS
from robot_control.params.config import build_law, build_model, build_trajectory, estimate_model, load_params
from robot_control.params.schema import default
from robot_control.ros.messages import goal_event, goal_from_msg, ns_stamp, setpoint_points, stamp_ns
from robot_control.ros.names import (
    SETPOINT_SUB_QOS,
    SETPOINT_TOPIC,
    STATE_QOS,
    STATE_TOPIC,
    TRACKING_ERROR_TOPIC,
)
from robot_control.testing import goal_msg

JOINTS = ['joint1', 'joint2']
GOAL_TOPIC = '/trajectory_publisher/joint_trajectory'
STATUS_TOPIC = '/trajectory_publisher/goal_status'
#: `ros2 topic pub`'s defaults
PUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
RUN_WAIT = 120.0          # wall seconds for a stretch of sim time on a loaded 2-core machine
WARNING_PERIOD = 0.2      # the rigs' publisher logs one line per kind per this period (wall, no sim time)
THROTTLE_WAIT = WARNING_PERIOD + 0.2
GOAL_GAP_NS = int(3e9 * default('goal_min_period'))   # between two goals, in stack time
REACHED = 1e-3            # rad: the arm at a goal's final point
TRACKING = 5e-3           # rad: the largest tracking error along a goal
ACCEPTED = 'goal accepted'
#: Stamped goals start this far (sim time) after the newest state the test saw: after the one the
#: publisher knows when the goal arrives, even on a loaded machine, so every setpoint from the start
#: is the goal's
AHEAD = 1_000_000_000
REJECTED = 'goal rejected, the running trajectory continues'


def stop_for_stats(proc) -> None:
    """SIGINT and wait for the stats (written in close(), also after an error).

    Known race outside this feature (nodes/spin.py): a SIGINT that lands while the Spinner
    converts a taken message raises pybind's "Unable to convert call argument '0' to Python
    object" instead of KeyboardInterrupt (seen 1 in 3 stops of this rig); that exit is let
    through, anything else fails.
    """
    code = proc.stop(signal.SIGINT)
    assert code == 0 or "Unable to convert call argument '0' to Python object" in proc.output(), proc.tail()


class GoalRig:
    TRAJ_ARGS: tuple[str, ...] = ()

    def __init__(self, launcher: Launcher, node: TestNode, stats: Path) -> None:
        self.node, self.stats = node, stats.with_name('trajectory_publisher.json')
        self.states = node.collect(JointState, STATE_TOPIC, STATE_QOS)
        self.setpoints = node.collect(JointTrajectory, SETPOINT_TOPIC, SETPOINT_SUB_QOS)
        self.errs = node.collect(JointState, TRACKING_ERROR_TOPIC, STATE_QOS)
        self.goal_pub = node.publisher(JointTrajectory, GOAL_TOPIC, PUB_QOS)
        self.status = node.collect(DiagnosticStatus, STATUS_TOPIC, GOAL_STATUS_QOS)
        law = ['-p', 'controller.law:=feedforward']
        self.plant = launcher.start(
            'sim_plant', PLANT, '-p', 'plant.timing:=lockstep', '-p', 'plant.command_timeout:=5.0', '-p',
            'case:=fast',
            '-p', 'wait_for_subscribers:=3',
            '-p', 'wait_for_ready:=[/computed_torque_controller/ready, /trajectory_publisher/ready]')
        self.traj = launcher.start('trajectory_publisher', TRAJECTORY, '-p', 'case:=fast', *law,
                                   '-p', 'announce_ready:=true', '-p', 'wait_for_setpoint_subscribers:=2',
                                   '-p', f'stats_file:={self.stats}',
                                   '-p', f'warning_period:={WARNING_PERIOD}', *self.TRAJ_ARGS)
        self.ctl = launcher.start('computed_torque_controller', CONTROLLER, *law, '-p',
                                  'announce_ready:=true',
                                  '-p', 'wait_for_subscribers:=1')
        wait_until(lambda: self.goal_pub.get_subscription_count() >= 1, START_TIMEOUT,
                   'the goal subscription')
        self.states.wait_count(1, START_TIMEOUT, 'the first state')
        # the core's view of what the publisher streams: t0 = 0 (lockstep), no start delay, no feed holds
        params = load_params(CONFIG)
        model = build_model(params)
        self.law = build_law(params, estimate_model(params, model), 'feedforward')
        self.plan = Plan(build_trajectory(params, model, 'fast'))
        self.clock = TrajectoryClock(0)
        self.accepted = 0
        self.rejected = 0
        self.sent = 0   # goals the publisher got (accepted or not): the next goal's id is sent + 1

    # -- what the test node saw ----------------------------------------------------------
    def newest(self) -> int:
        return stamp_ns(self.states.msgs[-1].header.stamp)

    def wait_state(self, ns: int) -> JointState:
        return self.states.wait(lambda m: next((x for x in reversed(m) if stamp_ns(x.header.stamp) >= ns),
                                               None),
                                RUN_WAIT, f'a state stamped t >= {ns / 1e9:.3f} s')

    def wait_setpoint(self, ns: int) -> None:
        """Until the test node has the streamed setpoint for stamp ns (its reader may lag the states')."""
        self.setpoints.wait(lambda m: m and setpoint_points(m[-1])[-1][0] >= ns, RUN_WAIT,
                            f'a setpoint stamped t >= {ns / 1e9:.3f} s')

    def streamed(self) -> dict[int, JointTrajectoryPoint]:
        """The newest setpoint per stamp (re-sent ones replace earlier ones, as in the controller)."""
        return {ns: pt for m in self.setpoints.msgs for ns, pt in setpoint_points(m)}

    # -- goals ---------------------------------------------------------------------------
    def send(self, msg: JointTrajectory) -> int:
        """Send a goal that must be accepted; mirror it in the core plan; returns its start stamp.

        A start-now goal (stamp 0) starts at the newest state the publisher has. In lockstep the
        plant runs as fast as the CPUs allow and can run ahead of a starved publisher before the
        goal's setpoints reach the controller, so the arm would lag the goal past its path
        tolerance. So the sim is held (SIGSTOP on the plant) from the send until the goal's
        setpoints are out: "now" is then the plant's time, as on a realtime plant.
        """
        n = len(self.traj.lines(ACCEPTED))
        now = not stamp_ns(msg.header.stamp)
        if now:
            self.plant.send(signal.SIGSTOP)
            time.sleep(0.1)   # the plant's last state reaches the publisher
        try:
            seen = len(self.setpoints.msgs)
            self.goal_pub.publish(msg)
            line = self.traj.wait_log(ACCEPTED, 30.0, count=n + 1)[n]
            start = int(round(float(re.search(r'from t=([0-9.]+) s', line).group(1)) * 1e3)) * 1_000_000
            # the goal's setpoints (re-sent from its start), as the test node and the controller get them
            if now:
                self.setpoints.wait(
                    lambda m: any(setpoint_points(x)[-1][0] >= start + 100_000_000 for x in m[seen:]),
                    RUN_WAIT, 'the goal\'s first setpoints')
                time.sleep(0.2)
        finally:
            if now:
                self.plant.send(signal.SIGCONT)
        self.sent += 1
        if stamp_ns(msg.header.stamp):
            assert start == stamp_ns(msg.header.stamp), line
        _, goal = goal_from_msg(msg, JOINTS)
        tau = self.clock.at(start)[0]
        self.plan.replace(tau, JointSpline(self.plan.sample(tau), goal))
        self.accepted += 1
        return start

    def check_stream(self, lo: int, hi: int) -> int:
        """Every streamed setpoint in [lo, hi] is the core plan's, effort = model torque; returns how many."""
        self.wait_setpoint(hi)
        got = {s: p for s, p in self.streamed().items() if lo <= s <= hi}
        assert got, f'no setpoints in [{lo / 1e9}, {hi / 1e9}]'
        for s, p in sorted(got.items()):
            sp = self.clock.sample(self.plan, s)
            np.testing.assert_allclose(p.positions, sp.q, atol=1e-9, err_msg=f't={s / 1e9}')
            np.testing.assert_allclose(p.velocities, sp.qd, atol=1e-9, err_msg=f't={s / 1e9}')
            np.testing.assert_allclose(p.accelerations, sp.qdd, atol=1e-8, err_msg=f't={s / 1e9}')
            np.testing.assert_allclose(p.effort, self.law.model_torque(sp), atol=1e-7, err_msg=f't={s / 1e9}')
        return len(got)

    def max_error(self, lo: int, hi: int) -> float:
        return max(float(np.max(np.abs(e.position))) for e in self.errs.msgs
                   if lo <= stamp_ns(e.header.stamp) <= hi)


@pytest.fixture(scope='class')
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[GoalRig]:
    yield from class_rig(tmp_path_factory, 'goal_rig', GoalRig)


def q_end(rig: GoalRig) -> np.ndarray:
    return rig.plan.base.sample(rig.plan.base.duration + 1.0).q


class TestTrajectoryGoals:
    def test_three_point_goal_now_in_another_joint_order(self, rig: GoalRig) -> None:
        rig.wait_state(2_300_000_000)  # the built-in case (2 s) is over: the arm rests at its end
        q0 = q_end(rig)
        pts = [(0.6, q0 + [0.3, -0.2], [0.4, -0.3], [0.0, 0.0]),
               (1.2, q0 + [0.6, -0.5], [0.2, -0.1], [-0.5, 0.3]),
               (2.0, q0 + [0.5, -0.6], [0.0, 0.0], [0.0, 0.0])]
        rev = [(t, q[::-1], v[::-1], a[::-1]) for t, q, v, a in pts]   # joint2 first
        start = rig.send(goal_msg(['joint2', 'joint1'], rev))
        assert 'quintic x3' in rig.traj.lines(ACCEPTED)[-1]
        end = start + 2_000_000_000
        final = rig.wait_state(end + 500_000_000)
        np.testing.assert_allclose(final.position, pts[-1][1], atol=REACHED)
        assert np.max(np.abs(final.velocity)) < 1e-2
        n = rig.check_stream(start, end + 200_000_000)
        assert n >= 440
        assert rig.max_error(start, end + 500_000_000) < TRACKING
        # the stream's setpoints already sent for stamps after the start were re-sent
        stamps = [ns for m in rig.setpoints.msgs for ns, _ in setpoint_points(m)]
        assert any(stamps.count(s) > 1 for s in set(stamps) if s >= start)

    def test_replacement_mid_run_is_followed_from_its_start(self, rig: GoalRig) -> None:
        q0 = np.asarray(rig.states.msgs[-1].position)
        s_a = rig.newest() + AHEAD
        a = [(1.3, q0 + [-0.4, 0.3], [-0.3, 0.2], None), (2.6, q0 + [-0.8, 0.5], [-0.2, 0.1], None),
             (4.0, q0 + [-1.0, 0.6], [0.0, 0.0], None)]
        assert rig.send(goal_msg(JOINTS, a, s_a)) == s_a
        assert 'cubic x3' in rig.traj.lines(ACCEPTED)[-1]
        rig.wait_state(s_a + 1_000_000_000)
        # replacement: joint2 only (joint1 held where A has it at B's start), velocities too
        s_b = rig.newest() + AHEAD
        assert s_b < s_a + 3_500_000_000
        q2 = float(rig.clock.sample(rig.plan, s_b).q[1])
        assert rig.send(goal_msg(['joint2'], [(0.8, [q2 - 0.2], [0.0], None), (1.6, [q2 - 0.3], [0.0], None)],
                                 s_b)) == s_b
        held_q1 = float(rig.clock.sample(rig.plan, s_b).q[0])
        end = s_b + 1_600_000_000
        final = rig.wait_state(end + 600_000_000)
        np.testing.assert_allclose(final.position, [held_q1, q2 - 0.3], atol=REACHED)
        rig.check_stream(s_a, s_b - 1)              # A up to B's start
        rig.check_stream(s_b, end + 200_000_000)    # B from its start on
        a_end = a[-1][1]
        assert abs(held_q1 - a_end[0]) > 0.1, 'B must visibly cut A short'
        assert rig.max_error(s_a, end + 600_000_000) < TRACKING

    def test_bad_goals_are_rejected_with_one_line_and_tracking_continues(self, rig: GoalRig) -> None:
        q0 = np.asarray(rig.states.msgs[-1].position)
        s_c = rig.newest() + AHEAD
        c = [(10.0, q0 + [0.5, 0.4], None, None), (20.0, q0 + [0.6, 0.5], None, None),
             (30.0, q0, None, None)]
        rig.send(goal_msg(JOINTS, c, s_c))
        good = (1.0, [0.1, 0.2], None, None)
        bad = {
            'decreasing times': (goal_msg(JOINTS,
                                          [(1.0, [0.1, 0.2], None, None), (0.5, [0.2, 0.2], None, None)]),
                                 'not strictly increasing: point 0 at 1 s, point 1 at 0.5 s'),
            'repeated times': (goal_msg(JOINTS, [good, (1.0, [0.2, 0.2], None, None)]),
                               'not strictly increasing: point 0 at 1 s, point 1 at 1 s'),
            'NaN': (goal_msg(JOINTS, [(1.0, [math.nan, 0.2], None, None)]), 'positions contain NaN or inf'),
            'inf': (goal_msg(JOINTS, [(1.0, [0.1, 0.2], [0.0, math.inf], None)]),
                    'velocities contain NaN or inf'),
            'unknown joint': (goal_msg(['joint1', 'elbow'], [good]), "unknown joints ['elbow']"),
            'mismatched lengths': (goal_msg(JOINTS, [(1.0, [0.1, 0.2, 0.3], None, None)]),
                                   'point 0: 3 positions for 2 joint names'),
            'end in the past': (goal_msg(JOINTS, [(0.5, [0.1, 0.2], None, None)], 1_000_000_000),
                                'goal ends in the past: start t=1.000 s + 0.5 s'),
            'no points': (goal_msg(JOINTS, []), 'no points'),
        }
        t_sent = rig.newest()
        n_accepted = len(rig.traj.lines(ACCEPTED))
        last = rig.newest()
        for kind, (msg, reason) in bad.items():
            before = len(rig.traj.lines(REJECTED))
            time.sleep(THROTTLE_WAIT)
            # goal_min_period counts in the stack's (lockstep) time, which a loaded machine slows
            rig.wait_state(last + GOAL_GAP_NS)
            last = rig.newest()
            rig.goal_pub.publish(msg)
            rig.traj.wait_log(REJECTED, 30.0, count=before + 1)
            time.sleep(0.2)   # and no second line for it
            new = rig.traj.lines(REJECTED)[before:]
            assert len(new) == 1, (kind, new)
            assert reason in new[0], (kind, new[0])
            assert '[WARN]' in new[0] and '+' not in new[0].split(reason)[-1], new[0]
            rig.rejected += 1
        assert len(rig.traj.lines(ACCEPTED)) == n_accepted
        # C runs on untouched: the stream is still C's, the arm follows it
        now = rig.newest()
        assert now > t_sent + 1_000_000_000, 'the run must go on while the bad goals come in'
        rig.wait_state(now + 200_000_000)
        rig.check_stream(s_c, now)
        assert rig.max_error(s_c, now) < TRACKING

    def test_stats_count_goals(self, rig: GoalRig) -> None:
        stop_for_stats(rig.traj)
        s = json.loads(rig.stats.read_text())
        assert (s['goals'], s['rejected_goals']) == (rig.accepted, rig.rejected), s


# =============================================================================================
# constraints: path and goal tolerances, goal time, and the goal events on ~/goal_status
# =============================================================================================

PATH_TOL, GOAL_TOL, GOAL_TIME = 0.05, 1e-3, 0.01


class ToleranceRig(GoalRig):
    TRAJ_ARGS = ('-p', f'constraints.path_tolerance:=[{PATH_TOL}, {PATH_TOL}]',
                 '-p', f'constraints.goal_tolerance:=[{GOAL_TOL}, {GOAL_TOL}]',
                 '-p', f'constraints.goal_time:={GOAL_TIME}')

    def events(self) -> list[tuple[int, str, dict[str, str]]]:
        return [(*goal_event(m), {v.key: v.value for v in m.values}) for m in self.status.msgs]

    def wait_end(self, goal: int) -> tuple[str, dict[str, str]]:
        """The first terminal event (anything but accepted) of goal id ``goal``: (state, values)."""
        return self.status.wait(
            lambda _: next(((st, v) for g, st, v in self.events() if g == goal and st != 'accepted'), None),
            RUN_WAIT, f'the end of goal {goal}')


@pytest.fixture(scope='class')
def tol_rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ToleranceRig]:
    yield from class_rig(tmp_path_factory, 'tol_rig', ToleranceRig)


class TestConstraints:
    def test_preempted_then_succeeded(self, tol_rig: ToleranceRig) -> None:
        rig = tol_rig
        rig.wait_state(2_300_000_000)
        q0 = q_end(rig)
        z = [0.0, 0.0]
        rig.send(goal_msg(JOINTS, [(3.0, q0 + [0.4, 0.4], z, z)]))
        rig.wait_state(rig.newest() + 500_000_000)
        start = rig.send(goal_msg(JOINTS, [(1.5, q0 + [0.2, -0.2], z, z)]))
        st, v = rig.wait_end(2)
        states = [(g, st) for g, st, _ in rig.events()]
        assert states == [(1, 'accepted'), (1, 'preempted'), (2, 'accepted'), (2, 'succeeded')], states
        done = int(v['stamp_ns'])
        assert start + 1_500_000_000 <= done <= start + 1_500_000_000 + 100_000_000   # at the end, not before
        ok, warn = DiagnosticStatus.OK, DiagnosticStatus.WARN
        assert [m.level for m in rig.status.msgs] == [ok, warn, ok, ok]

    def test_goal_tolerance_fails_after_goal_time(self, tol_rig: ToleranceRig) -> None:
        rig = tol_rig
        q0 = np.asarray(rig.states.msgs[-1].position)
        # a goal too short for the arm to follow, given as JTC takes it: the last point's velocities
        # make it used as given, so the first segment is linear at 1.5 rad/s (a positions-only goal
        # would be a velocity-continuous cubic), then the setpoint stops dead: the arm overshoots by
        # ~5e-3 rad (offline) and needs ~0.1 s to come within 1e-3, more than goal_time
        start = rig.send(goal_msg(JOINTS, [(0.3, q0 + [0.45, 0.0], None, None),
                                           (0.301, q0 + [0.45, 0.0], [0.0, 0.0], None)]))
        g = rig.sent
        st, v = rig.wait_end(g)
        assert st == 'failed', (st, v)   # not aborted: within the path tolerance
        assert start + 301_000_000 + int(GOAL_TIME * 1e9) < int(v['stamp_ns']) < start + 600_000_000
        assert 'violated 0.01 s after the end' in rig.status.msgs[-1].message
        assert rig.traj.lines(f'goal {g} failed')

    def test_path_tolerance_aborts_and_holds_position(self, tol_rig: ToleranceRig) -> None:
        rig = tol_rig
        q0 = np.asarray(rig.states.msgs[-1].position)
        # the first point at time 0: the setpoint jumps 0.3 rad (JTC does the same), beyond the path tolerance
        rig.send(goal_msg(JOINTS, [(0.0, q0 + [0.3, 0.0], None, None), (1.0, q0 + [0.3, 0.0], None, None)]))
        g = rig.sent
        st, v = rig.wait_end(g)
        assert st == 'aborted', (st, v)
        assert ('path tolerance violated' in rig.status.msgs[-1].message
                and 'holding position' in rig.traj.lines(f'goal {g} aborted')[0])
        at = int(v['stamp_ns'])
        held = next(np.asarray(m.position) for m in rig.states.msgs if stamp_ns(m.header.stamp) == at)
        assert abs(held[0] - q0[0]) < 0.3   # the measured position (0 if judged at the goal's first state)
        final = rig.wait_state(at + 1_000_000_000)
        rig.wait_setpoint(at + 1_000_000_000)
        # setpoints from the newest state the publisher had then on are re-sent with the hold; the
        # violating state may be older (same batch), and the ones in between were answered already
        after = sorted((s, p) for s, p in rig.streamed().items() if at < s <= at + 1_000_000_000)
        first = next(i for i, (_, p) in enumerate(after) if np.array_equal(p.positions, held))
        assert after[first][0] - at < 500_000_000, 'the hold came late'
        assert all(np.array_equal(p.positions, q0 + [0.3, 0.0]) for _, p in after[:first])   # goal 4's jump
        assert len(after) - first > 100
        for _, p in after[first:]:   # the stream holds the measured position, at rest
            np.testing.assert_array_equal(p.positions, held)
            np.testing.assert_array_equal(p.velocities, [0.0, 0.0])
        np.testing.assert_allclose(final.position, held, atol=PATH_TOL)
        assert np.max(np.abs(final.velocity)) < 0.05

    def test_a_far_future_state_does_not_judge_the_goal(self, tol_rig: ToleranceRig) -> None:
        """A state stamped 1000 s ahead, far from the goal, sent by another participant while a
        goal runs: it is ignored as implausible (counted), and the goal succeeds at its end. Judged
        by it, the goal would have failed at once: its time is long past the end plus goal_time."""
        rig = tol_rig
        q0 = np.asarray(rig.states.msgs[-1].position)
        z = [0.0, 0.0]
        pub = rig.node.publisher(JointState, STATE_TOPIC, STATE_QOS)
        # the trajectory publisher, the controller and the test node's own reader
        wait_until(lambda: pub.get_subscription_count() >= 3, START_TIMEOUT, 'the state readers')
        start = rig.send(goal_msg(JOINTS, [(1.0, q0 + [0.1, -0.1], z, z)]))
        fake = JointState(name=JOINTS, position=(q0 + 1.0).tolist(), velocity=[0.0, 0.0], effort=[0.0, 0.0])
        fake.header.stamp = ns_stamp(rig.newest() + 1000 * 1_000_000_000)
        pub.publish(fake)
        st, v = rig.wait_end(rig.sent)
        assert st == 'succeeded', (st, v)
        assert start + 1_000_000_000 <= int(v['stamp_ns']) <= start + 1_100_000_000
        rig.traj.wait_log('ignored: before the start', THROTTLE_WAIT + 30.0)

    def test_rejected_goal_event_and_stats(self, tol_rig: ToleranceRig) -> None:
        rig = tol_rig
        rig.goal_pub.publish(goal_msg(JOINTS, [(1.0, [math.nan, 0.0], None, None)]))
        rig.sent += 1
        st, _ = rig.wait_end(rig.sent)
        assert st == 'rejected' and rig.status.msgs[-1].level == DiagnosticStatus.WARN
        assert 'NaN' in rig.status.msgs[-1].message
        stop_for_stats(rig.traj)
        s = json.loads(rig.stats.read_text())
        seen = [st for _, st, _ in rig.events()]
        # the stats count what the events said, goal by goal (5 accepted, 1 rejected when the class ran whole)
        assert (s['goals'], s['rejected_goals'], s['succeeded_goals'], s['failed_goals'],
                s['aborted_goals']) == tuple(
            seen.count(k) for k in ('accepted', 'rejected', 'succeeded', 'failed', 'aborted')), (s, seen)
        assert s['goals'] == rig.accepted and s['rejected_goals'] == 1, s
        assert s['implausible_states'] >= 1, s


# =============================================================================================
# positions-only goals (velocity-continuous, not JTC's linear) and the limit check, on the slow case
# =============================================================================================

GOAL_START = 4_000_000_000       # the user's goal starts 4 s into the slow case
OFFSETS = (0.10, 0.25, 0.15)     # rad, both joints, at 1, 2, 3 s
EFFORT_LIMIT = 1000.0            # N m, config/lecture_2r.yaml


def clamped_spline_velocities(y: np.ndarray, v0: np.ndarray) -> list[np.ndarray]:
    """Velocities at knots 1 s apart of the C2 cubic spline through y (rows) from v0, at rest at the
    end (the same path as given with velocities)."""
    # v[i-1] + 4 v[i] + v[i+1] = 3 (y[i+1] - y[i-1]) at the interior knots 1 and 2, v[3] = 0
    a = np.array([[4.0, 1.0], [1.0, 4.0]])
    b = np.array([3 * (y[2] - y[0]) - v0, 3 * (y[3] - y[1])])
    v1, v2 = np.linalg.solve(a, b)
    return [v1, v2, np.zeros_like(v0)]


def run_user_goal(tmp_path: Path, velocities: bool, bad_goal: bool = False) -> dict:
    """The slow case with the user's 3-point goal at GOAL_START (positions only, or with the C2
    spline's velocities); the peak commanded torque before it and along it, the stats."""
    from robot_control.testing import Stack
    params = load_params(CONFIG)
    model = build_model(params)
    at = build_trajectory(params, model, 'slow').sample(GOAL_START / 1e9)   # trajectory time 0 = state 0
    y = np.array([at.q] + [at.q + d for d in OFFSETS])
    vs = clamped_spline_velocities(y, np.asarray(at.qd)) if velocities else [None] * 3
    pts = [(float(i + 1), y[i + 1], vs[i], None) for i in range(3)]
    out: dict = {}
    # 30 s, stopped once the errors this test judges have come: a lockstep plant runs as fast as it
    # can, and a starved test node that saw the first goal's success late sent the bad goal at the end
    # of a 10 s run (L34: one state after it, against the 100 judged)
    with Stack(CONFIG, case='slow', duration=30.0, work_dir=tmp_path,
               nodes=('sim_plant', 'computed_torque_controller', 'trajectory_publisher')) as stack:
        plant = stack.procs['sim_plant']
        # the publisher streams (has taken a state) before the plant stops: a goal before that is
        # refused, since it starts from the streamed setpoint
        wait_until(lambda: 'trajectory starts at' in stack.log('trajectory_publisher'), RUN_WAIT,
                   'the trajectory publisher to take its first state')
        plant.send_signal(signal.SIGSTOP)   # the goal reaches the publisher well before its start
        try:
            time.sleep(0.1)
            assert stamp_ns(stack.states.msgs[-1].header.stamp) < GOAL_START - 500_000_000
            goal = stack.send_goal(JOINTS, pts, GOAL_START)
        finally:
            plant.send_signal(signal.SIGCONT)
        state, status = stack.wait_goal(goal, timeout=RUN_WAIT)
        assert state == 'succeeded', (state, status.message)
        if bad_goal:
            # far past the effort limit: 1 rad in 0.2 s from rest (~2000 N m at its start)
            q = np.asarray(stack.states.msgs[-1].position)
            bad = stack.send_goal(JOINTS, [(0.2, q + [1.0, 0.0], None, None)])
            sent = stamp_ns(stack.states.msgs[-1].header.stamp)
            out['rejected'] = [(st, m.message) for g, st, m in stack.goal_events() if g == bad]
            log = stack.log('trajectory_publisher').splitlines()
            out['reject_lines'] = [ln for ln in log if REJECTED in ln]
            out['sent_ns'] = sent
        until = max(GOAL_START + 4_000_000_000, out.get('sent_ns', 0) + 1_000_000_000)
        stack.errors.wait(lambda m: bool(m) and stamp_ns(m[-1].header.stamp) >= until, RUN_WAIT,
                          f'tracking errors up to t={until / 1e9:g} s')
        codes = stack.stop()
        assert all(c in CLEAN_EXITS for c in codes.values()), codes
        errs = [(stamp_ns(m.header.stamp), np.asarray(m.effort), np.asarray(m.position))
                for m in stack.errors.msgs]
        out['stats'] = stack.stats
    out['before'] = max(float(np.max(np.abs(e))) for s, e, _ in errs if s < GOAL_START)
    out['peak'] = max(float(np.max(np.abs(e))) for s, e, _ in errs if GOAL_START <= s <= GOAL_START + 4e9)
    if bad_goal:
        out['error_after'] = max(float(np.max(np.abs(p))) for s, _, p in errs if s >= out['sent_ns'])
        out['steps_after'] = sum(1 for s, _, _ in errs if s >= out['sent_ns'])
    return out


def test_positions_only_goal_does_not_saturate_and_a_goal_past_the_limit_is_refused(tmp_path: Path) -> None:
    """The user's goal: +0.10/+0.25/+0.15 rad at 1/2/3 s, positions only, on the slow case. Linear (JTC)
    it peaked at 938 N m against the 1000 N m limit; velocity-continuous it stays within 1.2x of the
    same path given with velocities. A goal past the effort limit is then refused in one line."""
    given = run_user_goal(tmp_path / 'given', velocities=True)
    only = run_user_goal(tmp_path / 'positions', velocities=False, bad_goal=True)
    print(f"peak torque: before the goal {only['before']:.1f} N m; positions only {only['peak']:.1f} N m; "
          f"with velocities {given['peak']:.1f} N m")
    assert only['stats']['computed_torque_controller']['saturations'] == 0, only['stats']
    assert only['peak'] < EFFORT_LIMIT
    assert only['peak'] <= 1.2 * given['peak'], (only['peak'], given['peak'])
    # the bad goal: rejected, one line naming the joint, the time and the limit; the arm keeps tracking
    assert [st for st, _ in only['rejected']] == ['rejected'], only['rejected']
    reason = only['rejected'][0][1].removeprefix('rejected: ')   # goal_status: the state, then the line
    assert re.fullmatch(r'joint\d at t=\d+\.\d{3} s: feed-forward torque -?\d+ N m exceeds its effort limit '
                        r'1000 N m', reason), reason
    assert len(only['reject_lines']) == 1 and reason in only['reject_lines'][0], only['reject_lines']
    assert only['stats']['trajectory_publisher']['rejected_goals'] == 1, only['stats']['trajectory_publisher']
    assert only['steps_after'] > 100 and only['error_after'] < 1e-3, only

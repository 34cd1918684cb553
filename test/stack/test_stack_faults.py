"""Faults against the real nodes over DDS (loopback, private domain; see conftest.py).

The test process's own node plays the missing parts of the stack: it publishes states,
setpoints or commands and records what the node under test sends back.
"""
from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import yaml
from rclpy.duration import Duration
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from support.stack import (
    CHILD_ENV,
    CONFIG,
    CONTROLLER,
    PLANT,
    RECORDER,
    REPO,
    START_TIMEOUT,
    TRAJECTORY,
    Launcher,
    TestNode,
    class_rig,
    wait_until,
    write_yaml,
)
from trajectory_msgs.msg import JointTrajectory

from robot_control.bag import BagReader, reindex
from robot_control.core.trajectory import Setpoint
from robot_control.launch.runner import HELPER_PRIORITY_OFFSET
from robot_control.ros.messages import command_msg, ns_stamp, setpoint_msg, stamp_ns
from robot_control.ros.names import (
    COMMAND_QOS,
    COMMAND_TOPIC,
    READY_QOS,
    SETPOINT_QOS,
    SETPOINT_TOPIC,
    STATE_QOS,
    STATE_TOPIC,
    TRACKING_ERROR_TOPIC,
)

JOINTS = ['joint1', 'joint2']
PERIOD_NS = 5_000_000
#: Wait this long for something that must *not* happen, or for a reply that should come at once.
REPLY_TIMEOUT = 10.0
# rclpy throttles each warning call site (throttle_duration_sec=1.0 in the nodes): wait this
# long after a warning before provoking the next one from the same call site.
WARNING_PERIOD = 0.2      # the controller rig's warning_period (s, wall: no sim time)
THROTTLE_WAIT = WARNING_PERIOD + 0.2


def joint_state(ns: int, names, position, velocity, effort=()) -> JointState:
    msg = JointState()
    msg.header.stamp = ns_stamp(ns)
    msg.name = list(names)
    msg.position = [float(x) for x in position]
    msg.velocity = [float(x) for x in velocity]
    msg.effort = [float(x) for x in effort]
    return msg


# =============================================================================================
# computed_torque_controller: bad states and setpoints get no command, one warning each
# =============================================================================================

SP_T0_NS = 10_000_000_000   # setpoints at 10 s + k * 5 ms
N_SETPOINTS = 100           # all within 0.5 s: the controller prunes only setpoints > 1 s old
BAD_SP_NS = 9_000_000_000   # the stamp of the rejected setpoint (before every good one)


def sp_stamp(k: int) -> int:
    return SP_T0_NS + k * PERIOD_NS


def good_setpoint(k: int) -> Setpoint:
    return Setpoint(sp_stamp(k) / 1e9, np.array([0.3 + 1e-3 * k, 1.2 - 1e-3 * k]), np.array([0.1, -0.2]),
                    np.array([0.5, -0.5]))


class ControllerRig:
    """One controller process; the test node sends setpoints/states and collects replies."""

    def __init__(self, launcher: Launcher, node: TestNode, stats: Path) -> None:
        self.node, self.stats = node, stats
        self.sp_pub = node.publisher(JointTrajectory, SETPOINT_TOPIC, SETPOINT_QOS)
        self.state_pub = node.publisher(JointState, STATE_TOPIC, STATE_QOS)
        self.cmds = node.collect(Float64MultiArray, COMMAND_TOPIC, COMMAND_QOS)
        self.errs = node.collect(JointState, TRACKING_ERROR_TOPIC, STATE_QOS)
        self.proc = launcher.start('computed_torque_controller', CONTROLLER, '-p', 'wait_for_subscribers:=1',
                                   '-p', f'stats_file:={stats}', '-p', f'warning_period:={WARNING_PERIOD}')
        self.next_k = 0
        self.last_warning = 0.0
        self.rejected_states = 0
        wait_until(lambda: self.state_pub.get_subscription_count() >= 1
                   and self.sp_pub.get_subscription_count() >= 1
                   and self.cmds_publishers() >= 1, START_TIMEOUT, 'the controller to match the test node')
        for k in range(N_SETPOINTS):  # the controller's reader is volatile: only after our writer matched it
            self.sp_pub.publish(setpoint_msg(sp_stamp(k), JOINTS, good_setpoint(k)))
        # the last setpoint arrives last: once it has a command, the controller holds them all
        last = N_SETPOINTS - 1
        self.state_pub.publish(self.state(sp_stamp(last)))
        self.errs.wait(lambda m: any(stamp_ns(e.header.stamp) == sp_stamp(last) for e in m), START_TIMEOUT,
                       'the first tracking error')
        self.sync_commands()

    def cmds_publishers(self) -> int:
        return self.node.node.count_publishers(COMMAND_TOPIC)

    def stamp(self) -> int:
        """A setpoint stamp no state has used yet."""
        k, self.next_k = self.next_k, self.next_k + 1
        assert k < N_SETPOINTS - 1, 'test ran out of setpoint stamps'
        return sp_stamp(k)

    @staticmethod
    def state(ns: int, q=(0.31, 1.17), qd=(0.05, -0.1)) -> JointState:
        return joint_state(ns, JOINTS, q, qd)

    def sync_commands(self) -> None:
        """Wait until every command that goes with a received tracking error has arrived."""
        n = len(self.errs)
        self.cmds.wait(lambda m: len(m) >= n, REPLY_TIMEOUT, f'{n} commands (as many as tracking errors)')
        assert len(self.cmds) == len(self.errs), 'more commands than tracking errors'

    def exchange(self, msgs: list[JointState], expect: int) -> tuple[list[JointState],
                                                                     list[Float64MultiArray]]:
        """Publish states, wait for ``expect`` replies; returns the new (errors, commands)."""
        e0, c0 = len(self.errs), len(self.cmds)
        for m in msgs:
            self.state_pub.publish(m)
        self.errs.wait(lambda m: len(m) >= e0 + expect, REPLY_TIMEOUT, f'{expect} tracking errors')
        self.sync_commands()
        return self.errs.msgs[e0:], self.cmds.msgs[c0:]

    def throttle_gap(self) -> None:
        left = self.last_warning + THROTTLE_WAIT - time.monotonic()
        if left > 0:
            time.sleep(left)


@pytest.fixture(scope='class')
def controller(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ControllerRig]:
    """Class scope: its node's transient-local setpoints must not outlive these tests."""
    yield from class_rig(tmp_path_factory, 'ctl_rig', ControllerRig)


BAD_STATES = {
    'missing_joint': (lambda ns: joint_state(ns, ['joint1'], [0.3], [0.1]), "missing ['joint2']"),
    'unknown_joint': (lambda ns: joint_state(ns, JOINTS + ['joint3'], [0.3, 1.2, 0.0], [0.1, 0.1, 0.0]),
                      "unknown ['joint3']"),
    'renamed_joint': (lambda ns: joint_state(ns, ['joint1', 'elbow'], [0.3, 1.2], [0.1, 0.1]),
                      "missing ['joint2'], unknown ['elbow']"),
    'duplicate_joint': (lambda ns: joint_state(ns, ['joint1', 'joint1'], [0.3, 1.2], [0.1, 0.1]),
                        'duplicate joint names'),
    'position_too_long': (lambda ns: joint_state(ns, JOINTS, [0.3, 1.2, 0.0], [0.1, 0.1]),
                          'JointState.position has 3 values for 2 joints'),
    'velocity_empty': (lambda ns: joint_state(ns, JOINTS, [0.3, 1.2], []),
                       'JointState.velocity has 0 values for 2 joints'),
    'position_nan': (lambda ns: joint_state(ns, JOINTS, [math.nan, 1.2], [0.1, 0.1]),
                     'JointState.position contains NaN or inf'),
    'velocity_inf': (lambda ns: joint_state(ns, JOINTS, [0.3, 1.2], [0.1, -math.inf]),
                     'JointState.velocity contains NaN or inf'),
}


class TestController:
    def test_controller_reorders_joint_state(self, controller: ControllerRig) -> None:
        """The same offset from the setpoint, given in the other joint order and in model order
        (two stamps: a stamp is answered once), gives the same tracking error, in model order."""
        stamps = [controller.stamp(), controller.stamp()]
        offset = np.array([1e-3, -2e-3])   # near the setpoint: no saturation
        states = []
        for ns, names in zip(stamps, (['joint2', 'joint1'], JOINTS), strict=True):
            sp = good_setpoint((ns - SP_T0_NS) // PERIOD_NS)
            q, qd = sp.q + offset, sp.qd + [0.02, -0.05]
            order = [JOINTS.index(n) for n in names]
            states.append(joint_state(ns, names, tuple(q[order]), tuple(qd[order])))
        errs, cmds = controller.exchange(states, expect=2)
        assert [stamp_ns(e.header.stamp) for e in errs] == stamps
        assert all(list(e.name) == JOINTS for e in errs)
        for e in errs:   # e = q_d - q = -offset in model order; ignoring the names would give ~2 rad
            np.testing.assert_allclose(np.array(e.position), -offset, atol=1e-12)
        assert all(np.all(np.abs(np.array(c.data)) < 500.0) for c in cmds)   # limits are 1000 N m

    @pytest.mark.parametrize('case', list(BAD_STATES))
    def test_controller_rejects_bad_joint_state(self, controller: ControllerRig, case: str) -> None:
        make, reason = BAD_STATES[case]
        bad_ns, ok_ns = controller.stamp(), controller.stamp()
        warn = 'JointState rejected, no command sent'
        before = len(controller.proc.lines(warn))
        controller.throttle_gap()
        # the controller handles states in order: once the good state's reply is in, a reply to
        # the bad one would have come first
        errs, cmds = controller.exchange([make(bad_ns), controller.state(ok_ns)], expect=1)
        lines = controller.proc.wait_log(warn, REPLY_TIMEOUT, count=before + 1)
        controller.last_warning = time.monotonic()
        controller.rejected_states += 1
        assert [stamp_ns(e.header.stamp) for e in errs] == [ok_ns], 'a command was sent for the bad state'
        assert len(cmds) == 1
        new = lines[before:]
        assert len(new) == 1, new
        assert reason in new[0], new[0]
        assert new[0].startswith('[WARN]'), new[0]

    def test_controller_rejects_setpoint_with_wrong_joint_names(self, controller: ControllerRig) -> None:
        warn = 'setpoint rejected'
        assert controller.proc.lines(warn) == []
        bad = setpoint_msg(BAD_SP_NS, ['joint1', 'jointX'], good_setpoint(0))
        controller.sp_pub.publish(bad)
        lines = controller.proc.wait_log(warn, REPLY_TIMEOUT)
        assert len(lines) == 1, lines
        assert "missing ['joint2'], unknown ['jointX']" in lines[0], lines[0]
        # a state at the bad setpoint's stamp has no setpoint: no command (it waits, pending)
        ok_ns = controller.stamp()
        errs, cmds = controller.exchange([controller.state(BAD_SP_NS), controller.state(ok_ns)], expect=1)
        assert [stamp_ns(e.header.stamp) for e in errs] == [ok_ns], 'a command was sent with the bad setpoint'
        # control: with the right names, a state at that stamp gets its command. (The earlier
        # state there is obsolete once a newer state was commanded, so it is not released.)
        controller.sp_pub.publish(setpoint_msg(BAD_SP_NS, JOINTS, good_setpoint(0)))
        errs, _ = controller.exchange([controller.state(BAD_SP_NS)], expect=1)
        assert [stamp_ns(e.header.stamp) for e in errs] == [BAD_SP_NS]

    def test_controller_stats_count_rejections(self, controller: ControllerRig) -> None:
        n_cmds = len(controller.cmds)
        code = controller.proc.stop(signal.SIGINT)
        assert code == 0, controller.proc.tail()
        stats = json.loads(controller.stats.read_text())
        assert stats['rejected_states'] == controller.rejected_states
        assert stats['commands'] == n_cmds
        assert stats['rejected_setpoints'] == (1 if controller.proc.lines('setpoint rejected') else 0)


def test_controller_counts_a_stale_state_once(launch: Launcher, ros: TestNode, tmp_path: Path) -> None:
    sp_pub = ros.publisher(JointTrajectory, SETPOINT_TOPIC, SETPOINT_QOS)
    state_pub = ros.publisher(JointState, STATE_TOPIC, STATE_QOS)
    errs = ros.collect(JointState, TRACKING_ERROR_TOPIC, STATE_QOS)
    ros.collect(Float64MultiArray, COMMAND_TOPIC, COMMAND_QOS)
    stats = tmp_path / 'controller.json'
    ctl = launch.start('computed_torque_controller', CONTROLLER, '-p', 'wait_for_subscribers:=1',
                       '-p', f'stats_file:={stats}')
    wait_until(lambda: state_pub.get_subscription_count() >= 1 and sp_pub.get_subscription_count() >= 1,
               START_TIMEOUT, 'the controller to subscribe')
    sp_pub.publish(setpoint_msg(sp_stamp(0), JOINTS, good_setpoint(0)))
    state_pub.publish(ControllerRig.state(sp_stamp(0)))
    errs.wait_count(1, START_TIMEOUT, 'the first tracking error')      # the setpoint is in
    state_pub.publish(ControllerRig.state(sp_stamp(0) + 1_000_000_000))  # 1 s past the newest setpoint
    ctl.wait_log('setpoints are stale', REPLY_TIMEOUT)
    time.sleep(0.5)   # the symptom grows with time: ~20 counts per second while the state waits
    # a second with no command: it says what it waits for (the state, and the one setpoint it has)
    line = ctl.wait_log('active, no command for', REPLY_TIMEOUT)[0]
    assert 'pending state t=11.000 s' in line and '1 setpoints (t=10.000 s to t=10.000 s)' in line, line
    time.sleep(0.5)   # ... once: again only after SILENCE_REPEAT_S (a flood of it hid L49's log)
    assert len(ctl.lines('active, no command for')) == 1
    assert ctl.stop(signal.SIGINT) == 0, ctl.tail()
    s = json.loads(stats.read_text())
    assert len(errs) == 1 and s['commands'] == 1
    assert s['stale'] == 1, s


# =============================================================================================
# sim_plant: bad effort commands are rejected, counted, and replaced by the safe action
# =============================================================================================

def plant_args(timing: str, duration: float, timeout: float, stats: Path, wait_for: int = 1,
               safe_action: str = 'brake') -> list[str]:
    out: list[str] = []
    for p in (f'plant.timing:={timing}', f'plant.duration:={duration}', f'wait_for_subscribers:={wait_for}',
              f'plant.command_timeout:={timeout}', f'plant.safe_action:={safe_action}',
              f'stats_file:={stats}',
              'case:=fast'):
        out += ['-p', p]
    return out


def finite_state(msg: JointState) -> bool:
    return all(math.isfinite(x) for x in (*msg.position, *msg.velocity, *msg.effort))


def test_plant_rejects_bad_commands_and_brakes(launch: Launcher, ros: TestNode, tmp_path: Path) -> None:
    """Lockstep, so every step is deterministic: the test node answers each state itself."""
    bad = {10: [1.0, 2.0, 3.0], 20: [math.nan, 0.0], 30: [], 40: [0.0, math.inf]}
    huge = 45   # finite but far beyond the 1000 N m limits: accepted, and clipped
    cmd_pub = ros.publisher(Float64MultiArray, COMMAND_TOPIC, COMMAND_QOS)

    def respond(msg: JointState) -> None:
        k = stamp_ns(msg.header.stamp) // PERIOD_NS
        if k == 0:  # never lose the first answer to a late match
            wait_until(lambda: cmd_pub.get_subscription_count() >= 1, START_TIMEOUT,
                       'the plant command match')
        data = [1e300, -1e300] if k == huge else bad.get(k, [0.0, 0.0])  # zero effort: the arm falls
        cmd_pub.publish(command_msg(stamp_ns(msg.header.stamp), np.array(data)))  # names the state it answers

    states = ros.collect(JointState, STATE_TOPIC, STATE_QOS, on_message=respond)
    stats = tmp_path / 'plant.json'
    plant = launch.start('sim_plant', PLANT, *plant_args('lockstep', 0.25, 5.0, stats))
    assert plant.wait(START_TIMEOUT + 30) == 0, plant.tail()
    msgs = states.wait_count(51, REPLY_TIMEOUT, 'states')
    assert len(msgs) == 51
    assert [stamp_ns(m.header.stamp) for m in msgs] == [k * PERIOD_NS for k in range(51)]
    assert all(finite_state(m) for m in msgs), 'the plant published NaN or inf'
    for k in range(50):
        v_next = np.array(msgs[k + 1].velocity)
        if k in bad:   # braked over step k: held in place, velocity 0
            np.testing.assert_array_equal(v_next, [0.0, 0.0], err_msg=f'step {k}')
            np.testing.assert_array_equal(msgs[k + 1].position, msgs[k].position, err_msg=f'step {k}')
            np.testing.assert_array_equal(msgs[k + 1].effort, [0.0, 0.0], err_msg=f'step {k}')
        elif k == huge:
            np.testing.assert_array_equal(msgs[k + 1].effort, [1000.0, -1000.0])
        else:          # zero effort applied: gravity moves it
            assert np.any(v_next != 0.0), f'step {k}: velocity 0 after a valid command'
    s = json.loads(stats.read_text())
    assert s['rejected_commands'] == len(bad)
    assert s['commands'] == 51 - len(bad)
    assert s['safe_steps'] == len(bad)
    assert s['timeouts'] == 0
    assert s['states'] == 51
    lines = plant.lines('effort command rejected')
    assert lines and '(3 values for 2 joints)' in lines[0], plant.tail()


def braked(msg: JointState) -> bool:
    return list(msg.velocity) == [0.0, 0.0]


def test_controller_killed_plant_brakes_then_resumes(launch: Launcher, ros: TestNode, tmp_path: Path) -> None:
    timeout = 0.2
    states = ros.collect(JointState, STATE_TOPIC, STATE_QOS)
    errs = ros.collect(JointState, TRACKING_ERROR_TOPIC, STATE_QOS)
    stats = tmp_path / 'plant.json'
    # the plant starts once the test node, the trajectory publisher and the controller listen
    # the plant and the controllers at the runner's real-time priority, as in a realtime run: beside
    # two CPU hogs without it, late ticks moved the arm on while braking (0.045 rad off, L8)
    rt = ('-p', 'realtime_priority:=50')
    plant = launch.start('sim_plant', PLANT, *plant_args('realtime', 0.0, timeout, stats, wait_for=3), *rt)
    # ... and the stream at the runner's helper priority: at normal priority beside two hogs it fell
    # 0.6 s behind the states in L51, and the restarted controller found only stale setpoints
    traj = launch.start('trajectory_publisher', TRAJECTORY, '-p', 'case:=fast',
                        '-p', f'realtime_priority:={50 - HELPER_PRIORITY_OFFSET}')
    ctl = launch.start('computed_torque_controller', CONTROLLER, '-p', 'wait_for_subscribers:=1', *rt)
    errs.wait_count(40, START_TIMEOUT, 'tracking errors from the first controller')
    states.wait(lambda m: any(not braked(x) for x in m), REPLY_TIMEOUT, 'a moving state')

    # both lines also come at start-up (no command yet): count the new ones
    safe_line, resume_line = ('applying safe action brake, feed hold from',
                              'on-time command again: resuming at')
    n_safe = len(plant.lines(safe_line))
    # a loaded machine may have the plant braking on a late command right now: then the kill
    # starts no new safe action, and the braked states below are what shows it
    braking_at_kill = n_safe > len(plant.lines(resume_line))
    ctl.proc.kill()   # SIGKILL
    ctl.wait(REPLY_TIMEOUT)
    n_err = len(errs)
    s_last = max(stamp_ns(e.header.stamp) for e in errs.msgs)  # newest state the killed one answered
    n0 = len(states)
    first = states.wait(lambda m: next((x for x in m[n0:] if braked(x) and stamp_ns(x.header.stamp) > s_last),
                                       None),
                        REPLY_TIMEOUT, 'a braked state')
    # noticed within the timeout, on the plant's own clock: realtime stamps are its tick instants
    # (missed ticks skipped), so the test process's own delays under load do not count. No lower
    # bound: a starved plant brakes at its next tick; the lockstep test below checks that the
    # wait lasts the whole timeout.
    waited = (stamp_ns(first.header.stamp) - s_last) / 1e9
    # ... unless the plant itself did not run: a stalled plant skips the ticks it missed, so its
    # stamps jump (L46: 1.005 s, the plant's clock 1.26 s behind the wall beside two hogs). Then
    # count the ticks it ran in between (states seen; one the test node missed only lowers it)
    ran = len({stamp_ns(x.header.stamp) for x in states.msgs if s_last < stamp_ns(x.header.stamp)
               < stamp_ns(first.header.stamp)})
    assert waited < timeout + 0.5 or ran * PERIOD_NS / 1e9 < timeout + 0.5, (waited, ran)
    if not braking_at_kill:
        plant.wait_log(safe_line, REPLY_TIMEOUT, count=n_safe + 1)
    # states keep coming, braked: velocity 0, position held
    i0 = next(i for i, x in enumerate(states.msgs) if x is first)
    states.wait_count(i0 + 40, REPLY_TIMEOUT, 'states while braked')
    held = states.msgs[i0:i0 + 40]
    assert all(braked(x) for x in held)
    assert all(list(x.position) == list(first.position) for x in held)
    assert all(finite_state(x) for x in states.msgs)
    # a tracking error in flight at the kill may land after it (Q9): the killed controller answered
    # no state from the first braked one on; what it sent is all in by now
    first_ns = stamp_ns(first.header.stamp)
    assert all(stamp_ns(e.header.stamp) < first_ns for e in errs.msgs), \
        'tracking errors from a killed controller'
    n_err = len(errs)

    # a new controller process: commands again, the arm moves and follows the trajectory. Once the
    # killed one has left the graph (its lease, 5 s): a reader started before that, on the port the
    # SIGKILL left in shared memory, got its first message 2-3 s late (a bare rclpy pair, quiet
    # machine; UDP alone: on time); beside two hogs the restarted controller got none in 30 s (L47)
    wait_until(lambda: ros.node.count_publishers(TRACKING_ERROR_TOPIC) == 0, 10.0,
               'the killed controller to leave the graph')
    time.sleep(0.5)   # the plant's and the stream's participants drop it at about the same time
    n_resume = len(plant.lines(resume_line))
    launch.start('computed_torque_controller', CONTROLLER, '-p', 'wait_for_subscribers:=1', *rt)
    errs.wait_count(n_err + 1, START_TIMEOUT, 'tracking errors from the new controller')
    plant.wait_log(resume_line, REPLY_TIMEOUT, count=n_resume + 1)
    s_new = stamp_ns(errs.msgs[n_err].header.stamp)
    states.wait(lambda m: any(not braked(x) and stamp_ns(x.header.stamp) > s_new for x in m), REPLY_TIMEOUT,
                'a moving state after the restart')
    e_first = np.max(np.abs(errs.msgs[n_err].position))
    errs.wait(lambda m: len(m) > n_err + 20 and np.max(np.abs(m[-1].position)) < 1e-3, REPLY_TIMEOUT,
              'the tracking error to settle below 1e-3 rad')
    moved = [x for x in states.msgs if stamp_ns(x.header.stamp) > s_new]
    assert any(list(x.position) != list(first.position) for x in moved)
    # the feed hold: trajectory time stood still while the arm was braked, so the new controller
    # finds the arm near its setpoint instead of far behind a trajectory that ran on
    traj.wait_log('trajectory time stands still', REPLY_TIMEOUT)
    traj.wait_log('trajectory resumes', REPLY_TIMEOUT)
    # held: the arm stops where trajectory time stood, give or take the periods it ran on under the
    # last command before braking (max_late_periods 3, and a tick or two missed under load: at the
    # fast case's 1.58 rad/s, 6 periods are 0.047 rad; Q20 saw 0.032). Without the hold the arm would
    # be a whole outage behind a trajectory that ran on (the case lasts 2 s): tenths of a radian
    assert e_first < 0.06, f'the arm was {e_first:.3g} rad off the trajectory after the hold: no feed hold'
    assert plant.stop(signal.SIGINT) == 0, plant.tail()
    s = json.loads(stats.read_text())
    assert s['safe_steps'] >= 40 and s['timeouts'] >= 40
    assert s['rejected_commands'] == 0


def test_lockstep_plant_waits_at_most_the_timeout(launch: Launcher, ros: TestNode, tmp_path: Path) -> None:
    states = ros.collect(JointState, STATE_TOPIC, STATE_QOS)
    stats = tmp_path / 'plant.json'
    timeout = 1.0
    plant = launch.start('sim_plant', PLANT, *plant_args('lockstep', 0.01, timeout, stats))  # steps 0, 1, 2
    assert plant.wait(START_TIMEOUT + 10) == 0, plant.tail()
    with states.cond:
        items = list(states.items)
    assert [stamp_ns(m.header.stamp) for _, m in items] == [0, PERIOD_NS, 2 * PERIOD_NS]
    gaps = np.diff([t for t, _ in items])
    # each step waited for the timeout, and not much longer (generous slack for a busy machine)
    # (receive times: a late first delivery shortens the first gap)
    assert np.all(gaps > 0.6 * timeout) and np.all(gaps < timeout + 1.5), gaps
    lines = plant.lines('lockstep: no command')
    assert lines and f'no command for step 0 within {timeout:g} s (wall)' in lines[0], plant.tail()
    s = json.loads(stats.read_text())
    assert (s['timeouts'], s['safe_steps'], s['commands'], s['states']) == (3, 2, 0, 3)
    assert all(braked(m) for _, m in items)


def test_lockstep_plant_held_past_its_timeout_takes_the_answer_that_came_meanwhile(
        launch: Launcher, ros: TestNode, tmp_path: Path) -> None:
    """A plant descheduled past command_timeout (here SIGSTOP; on a VM, a stall) with its answer on
    the way: it takes what its DDS threads deliver once it runs again, and does not brake."""
    states = ros.collect(JointState, STATE_TOPIC, STATE_QOS)
    cmd_pub = ros.publisher(Float64MultiArray, COMMAND_TOPIC, COMMAND_QOS)
    stats = tmp_path / 'plant.json'
    plant = launch.start('sim_plant', PLANT, *plant_args('lockstep', 0.01, 0.3, stats))  # steps 0, 1, 2
    wait_until(lambda: cmd_pub.get_subscription_count() >= 1, START_TIMEOUT, 'the plant\'s command reader')
    for k in range(2):   # steps 0 and 1: the answer is sent while the plant is held, for 3 timeouts
        states.wait_count(k + 1, START_TIMEOUT, f'state {k}')
        plant.send(signal.SIGSTOP)
        try:
            cmd_pub.publish(command_msg(k * PERIOD_NS, np.zeros(2)))
            time.sleep(1.0)
        finally:
            plant.send(signal.SIGCONT)
    assert plant.wait(START_TIMEOUT + 10) == 0, plant.tail()
    s = json.loads(stats.read_text())
    # step 2 is the last (never applied): its timeout is the only one
    assert (s['timeouts'], s['safe_steps'], s['commands'], s['states']) == (1, 0, 2, 3), (s, plant.tail())


# =============================================================================================
# invalid parameters: exit code 2 and one line naming the parameter
# =============================================================================================

def _bad_params_files(d: Path) -> dict[str, Path]:
    base = yaml.safe_load(CONFIG.read_text())
    neg = yaml.safe_load(CONFIG.read_text())
    neg['/**']['ros__parameters']['robot']['joint2']['mass'] = -8.0
    no_robot = yaml.safe_load(CONFIG.read_text())
    del no_robot['/**']['ros__parameters']['robot']
    rate = yaml.safe_load(CONFIG.read_text())
    rate['/**']['ros__parameters']['plant']['rate_hz'] = 'fast'
    assert base != neg
    bad_yaml = d / 'broken_params.yaml'
    bad_yaml.write_text('/**:\n  ros__parameters:\n    controller: {law: [computed_torque\n')
    return {'negative_mass': write_yaml(d / 'negative_mass.yaml', neg),
            'no_robot': write_yaml(d / 'no_robot.yaml', no_robot), 'bad_yaml': bad_yaml,
            'rate_string': write_yaml(d / 'rate_string.yaml', rate)}


# case -> (module, params files (names from _bad_params_files or 'config'), extra ros args, name to find)
INVALID = {
    'unknown_law': (CONTROLLER, ['config'], ['-p', 'controller.law:=foo'], 'controller.law'),
    'negative_gain': (CONTROLLER, ['config'], ['-p', 'controller.natural_frequency:=[-1.0,75.0]'],
                      'controller.natural_frequency'),
    'negative_mass_controller': (CONTROLLER, ['negative_mass'], [], 'robot.joint2.mass'),
    'negative_mass_plant': (PLANT, ['negative_mass'], [], 'robot.joint2.mass'),
    'no_robot_controller': (CONTROLLER, ['no_robot'], [], 'robot: missing robot description'),
    'no_robot_plant': (PLANT, ['no_robot'], [], 'robot: missing robot description'),
    'no_robot_trajectory': (TRAJECTORY, ['no_robot'], [], 'robot: missing robot description'),
    'plant_safe_action': (PLANT, ['config'], ['-p', 'plant.safe_action:=explode'], 'plant.safe_action'),
    'plant_effort_limits': (PLANT, ['config'], ['-p', 'plant.effort_limits:=[-1.0, 2.0]'],
                            'plant.effort_limits'),
    # in a file: rcl silently keeps the file's double when `-p plant.rate_hz:=fast` overrides it
    'plant_rate_type': (PLANT, ['rate_string'], [], 'plant.rate_hz'),
    'plant_negative_timeout': (PLANT, ['config'], ['-p', 'plant.command_timeout:=-1.0'],
                               'plant.command_timeout'),
    'recorder_no_bag_path': (RECORDER, [], [], 'bag_path'),
    'recorder_batch_period': (RECORDER, [], ['-p', 'bag_path:=/tmp/robot_control_test_never_created',
                                            '-p', 'batch_period:=-0.01'], 'batch_period'),
    'trajectory_poll_period': (TRAJECTORY, ['config'], ['-p', 'poll_period:=1.0'], 'poll_period'),
    'bad_yaml_file': (CONTROLLER, ['bad_yaml'], [], 'broken_params.yaml'),
}


INVALID_BATCH = 4


@pytest.fixture(scope='module')
def invalid_runs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, tuple[int, str]]]:
    """The invalid-parameter nodes, INVALID_BATCH at a time (they only start and exit):
    case -> (code, output).  All 15 at once on 2 cores once left one still exiting after 60 s."""
    d = tmp_path_factory.mktemp('params')
    files = _bad_params_files(d)
    files['config'] = CONFIG
    launcher = Launcher(d / 'logs')
    cases = list(INVALID.items())
    results: dict[str, tuple[int, str]] = {}
    try:
        for i in range(0, len(cases), INVALID_BATCH):
            procs = {case: launcher.start(f'invalid_{case}', module, *args, params=[files[p] for p in params])
                     for case, (module, params, args, _) in cases[i:i + INVALID_BATCH]}
            results.update({case: (p.wait(START_TIMEOUT + 30), p.output()) for case, p in procs.items()})
        yield results
    finally:
        launcher.close()


@pytest.mark.parametrize('case', list(INVALID))
def test_invalid_parameters_exit_naming_the_parameter(invalid_runs, case: str) -> None:
    code, out = invalid_runs[case]
    name = INVALID[case][3]
    if case == 'bad_yaml_file':   # rclpy itself rejects the file, before the node exists
        assert code != 0, out
        assert name in out, out
        return
    assert code == 2, out
    lines = [ln for ln in out.splitlines() if 'invalid parameter' in ln]
    assert len(lines) == 1, out
    assert name in lines[0], lines[0]
    assert 'Traceback' not in out, out


# =============================================================================================
# bag_recorder: SIGINT/SIGTERM finish the bag; after SIGKILL the bag is readable and repairable
# =============================================================================================

class RecorderRig:
    def __init__(self, launch: Launcher, node: TestNode, tmp_path: Path) -> None:
        self.bag, self.stats = tmp_path / 'bag', tmp_path / 'recorder.json'
        # deep history: a burst sent while the recorder's reader is still matching is re-sent, not dropped
        deep = QoSProfile(depth=1000, reliability=STATE_QOS.reliability, durability=STATE_QOS.durability)
        self.state_pub = node.publisher(JointState, STATE_TOPIC, deep)
        self.cmd_pub = node.publisher(Float64MultiArray, COMMAND_TOPIC, deep)
        self.proc = launch.start('bag_recorder', RECORDER, '-p', f'bag_path:={self.bag}', '-p',
                                 f'stats_file:={self.stats}', '-p', 'flush_period:=0.1', params=[])
        wait_until(lambda: self.state_pub.get_subscription_count() >= 1
                   and self.cmd_pub.get_subscription_count() >= 1,
                   START_TIMEOUT, 'the recorder to subscribe')
        self.sent = {STATE_TOPIC: 0, COMMAND_TOPIC: 0}

    def publish(self, n_states: int, n_cmds: int) -> None:
        for i in range(max(n_states, n_cmds)):
            if i < n_states:
                k = self.sent[STATE_TOPIC]
                self.state_pub.publish(joint_state(k * PERIOD_NS, JOINTS, [0.1 * k, 0.2], [0.0, 1.0]))
                self.sent[STATE_TOPIC] += 1
            if i < n_cmds:
                self.cmd_pub.publish(Float64MultiArray(data=[float(i), -1.0]))
                self.sent[COMMAND_TOPIC] += 1

    def wait_flushed(self) -> None:
        """Wait until the recorder's file (read while it records) holds everything sent."""
        total = sum(self.sent.values())
        for pub in (self.state_pub, self.cmd_pub):
            assert pub.wait_for_all_acked(Duration(seconds=REPLY_TIMEOUT)), 'the recorder did not ack'

        def readable() -> bool:
            try:
                return BagReader(self.bag).message_count >= total
            except Exception:  # not created yet
                return False
        wait_until(readable, REPLY_TIMEOUT, f'{total} messages in the live bag', poll=0.1)


def topic_counts(bag: Path) -> dict[str, int]:
    counts: dict[str, int] = {}
    with BagReader(bag) as r:
        for m in r.messages():
            counts[m.topic] = counts.get(m.topic, 0) + 1
    return counts


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_recorder_stopped_cleanly_writes_complete_bag(launch: Launcher, ros: TestNode, tmp_path: Path,
                                                      sig) -> None:
    rig = RecorderRig(launch, ros, tmp_path)
    rig.publish(30, 20)
    rig.wait_flushed()
    assert not (rig.bag / 'metadata.yaml').exists()
    assert rig.proc.stop(sig) == 0, rig.proc.tail()
    assert (rig.bag / 'metadata.yaml').is_file()
    with BagReader(rig.bag) as r:
        assert r.indexed is True and r.complete is True
        assert r.message_count == 50
    stats = json.loads(rig.stats.read_text())
    assert stats['messages'] == 50
    assert stats['topics'] == topic_counts(rig.bag) == rig.sent
    meta = yaml.safe_load((rig.bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['message_count'] == 50
    assert {t['topic_metadata']['name']: t['message_count']
            for t in meta['topics_with_message_count']} == rig.sent
    assert rig.proc.lines('bag closed: 50 messages')
    with BagReader(rig.bag) as r:
        msgs = list(r.messages())
    # log time = DDS reception, publish time = the publisher's source time (rmw message info);
    # a sample re-sent while the recorder was still matching arrives late, hence 10 s
    transit = [m.log_time_ns - m.publish_time_ns for m in msgs]
    assert all(0 < t < 10_000_000_000 for t in transit), transit


def test_recorder_sigkill_leaves_readable_repairable_bag(launch: Launcher, ros: TestNode,
                                                         tmp_path: Path) -> None:
    rig = RecorderRig(launch, ros, tmp_path)
    rig.publish(30, 20)
    rig.wait_flushed()
    rig.publish(10, 10)    # some of these may sit in the open chunk: lost with the process
    rig.proc.proc.send_signal(signal.SIGKILL)
    assert rig.proc.wait(REPLY_TIMEOUT) == -signal.SIGKILL
    assert not (rig.bag / 'metadata.yaml').exists()
    assert not rig.stats.exists()
    with BagReader(rig.bag) as r:
        assert r.indexed is False
        n_read = r.message_count
    before = topic_counts(rig.bag)
    assert 50 <= sum(before.values()) == n_read <= 70
    assert before[STATE_TOPIC] >= 30 and before[COMMAND_TOPIC] >= 20
    out = reindex(rig.bag)
    assert (rig.bag / 'metadata.yaml').is_file()
    assert out['message_count'] == n_read
    assert out['topics'] == before
    meta = yaml.safe_load((rig.bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['message_count'] == n_read
    assert {t['topic_metadata']['name']: t['message_count']
            for t in meta['topics_with_message_count']} == before
    with BagReader(rig.bag) as r:
        assert r.indexed is True
    assert topic_counts(rig.bag) == before


def test_interrupt_during_start_up_exits_130_without_traceback() -> None:
    """A SIGINT before rclpy's handler is installed raises KeyboardInterrupt in start-up."""
    code = ('import sys\n'
            'from robot_control.ros.spin import run\n'
            'def factory(node):\n'
            '    raise KeyboardInterrupt\n'
            "sys.exit(run('startup_probe', factory, []))\n")
    done = subprocess.run([sys.executable, '-c', code], env=CHILD_ENV, cwd=REPO, capture_output=True,
                          text=True,
                          timeout=START_TIMEOUT)
    assert done.returncode == 130, done.stderr
    assert 'interrupted during start-up' in done.stderr
    assert 'Traceback' not in done.stderr


# =============================================================================================
# start barrier: the recorder says when its side of every match is there; the plant waits
# =============================================================================================

def test_recorder_announces_ready_once_every_topic_has_a_publisher(launch: Launcher, ros: TestNode,
                                                                   tmp_path: Path) -> None:
    ready = ros.collect(String, '/bag_recorder/ready', READY_QOS)
    state_pub = ros.publisher(JointState, STATE_TOPIC, STATE_QOS)
    proc = launch.start('bag_recorder', RECORDER, '-p', f'bag_path:={tmp_path / "bag"}',
                        '-p', f'topics:={json.dumps([STATE_TOPIC, COMMAND_TOPIC])}', '-p',
                        'announce_ready:=true',
                        params=[])
    wait_until(lambda: state_pub.get_subscription_count() >= 1, START_TIMEOUT, 'the recorder')
    time.sleep(1.0)
    assert ready.msgs == [], f'ready while {COMMAND_TOPIC} had no publisher'
    ros.publisher(Float64MultiArray, COMMAND_TOPIC, COMMAND_QOS)
    ready.wait_count(1, START_TIMEOUT, 'the ready message')
    assert ready.msgs[0].data == f'{STATE_TOPIC},{COMMAND_TOPIC}'
    time.sleep(0.3)
    assert len(ready) == 1, 'ready is said once'
    assert proc.stop(signal.SIGINT) == 0, proc.tail()


def test_plant_waits_for_the_ready_message(launch: Launcher, ros: TestNode, tmp_path: Path) -> None:
    states = ros.collect(JointState, STATE_TOPIC, STATE_QOS)
    # no controller here: its first command is not waited for (plant.start_timeout) longer than needed
    plant = launch.start('sim_plant', PLANT, *plant_args('realtime', 0.25, 0.2, tmp_path / 'plant.json'),
                         '-p', 'wait_for_ready:=[/test/a/ready, /test/b/ready]',
                         '-p', 'plant.start_timeout:=0.5')
    plant.wait_log('realtime effort plant')
    wait_until(lambda: ros.node.count_publishers(STATE_TOPIC) >= 1, START_TIMEOUT, 'the plant')
    ros.publisher(String, '/test/a/ready', READY_QOS).publish(String(data='a'))
    wait_until(lambda: plant.lines('/test/a/ready: a'), START_TIMEOUT, 'the first ready message')
    time.sleep(0.5)
    assert states.msgs == [] and plant.running(), 'the plant stepped before every ready message'
    ros.publisher(String, '/test/b/ready', READY_QOS).publish(String(data='b'))
    states.wait_count(10, START_TIMEOUT, 'states after the ready messages')
    assert plant.wait(START_TIMEOUT) == 0, plant.tail()
    assert plant.lines('/test/b/ready: b'), plant.tail()

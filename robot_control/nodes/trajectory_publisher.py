"""trajectory_publisher: streams the desired trajectory as one-point JointTrajectory messages.

Trajectory time 0 is the stamp of the first /joint_states message, so one node serves
lockstep and realtime; `start_delay` holds the start point at rest first. Setpoints are on
the control grid t0 + k * period, published `lookahead` s ahead of the newest state so the
controller never waits on them; off the loop, it tops the stream up every `poll_period`.
With the feed-forward law `effort` carries the model torque, computed here, off the loop.
A feed hold stops trajectory time; on release it ramps back (docs/timing.md).

Trajectory goals (JTC's semantics and constraints) arrive on `~/joint_trajectory` and are
taken here, not in the controller, because this node owns the stream: the controller keeps
one input. A bad goal is refused in one line, and so is one past a joint's position, velocity
or effort limit (its model torque along the goal); each goal's events are latched on
`~/goal_status`. At most one goal per `goal_min_period` is taken, and at most MAX_GOAL_BYTES /
MAX_GOAL_POINTS: the stream's thread checks it. With a tolerance or goal time set, every state
taken while a goal runs is checked in order (the state subscription is 100 deep).
See docs/trajectory_goals.md.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.node import Node
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from robot_control.core.joint_trajectory import GoalRate, JointGoal, JointSpline, Plan, Waypoint, check_limits
from robot_control.core.laws import FeedForward
from robot_control.core.simulate import period_ns
from robot_control.core.trajectory import Setpoint, TrajectoryClock
from robot_control.core.validation import ConfigError
from robot_control.params import schema
from robot_control.params.config import build_law, build_model, build_trajectory, estimate_model, float_list
from robot_control.ros.diagnostics import Diagnostics, Threshold, Window
from robot_control.ros.live_params import LiveParameters
from robot_control.ros.logs import Throttle, capped
from robot_control.ros.messages import (
    MAX_SETPOINT_POINTS,
    InputError,
    goal_from_raw,
    goal_status_msg,
    goal_tag,
    joint_state_arrays,
    parse_feed_hold,
    receive_joint_state,
    setpoints_msg,
    stamp_ns,
    warm_up,
)
from robot_control.ros.names import (
    FEED_HOLD_QOS,
    FEED_HOLD_TOPIC,
    SETPOINT_NAME,
    SETPOINT_QOS,
    SETPOINT_SUB_QOS,
    STATE_NAME,
    STATE_SUB_QOS,
)
from robot_control.ros.node_params import declare_parameters, node_params
from robot_control.ros.spin import ReadyAnnouncer, publish_counted, run, write_stats

#: A state stamped further than this after the newest one is not believed (a plant stall is seconds).
MAX_STATE_JUMP_NS = 10_000_000_000
#: Lockstep (sim time): the stream leads by at least this many polls' worth of the sim time that
#: passed in the last one. Sim time there runs faster than wall time (7x at 200 Hz), and a lead of
#: `lookahead` alone ran out between polls: the controller waited for setpoints (lockstep at
#: 200 Hz stepped 1461 steps/s with a 0.2 s lead, 2004 with 1.0 s). Realtime: one poll is one
#: poll_period of sim time, far below `lookahead`, so this changes nothing there.
LOCKSTEP_LEAD_POLLS = 4
#: ... and by at most this much sim time (and half the controller's setpoint history): well inside
#: the controller's max_setpoint_ahead (10 s), past which it drops a setpoint as implausible
LOCKSTEP_MAX_LEAD_NS = 2_000_000_000

from robot_control.ros.names import GOAL_NAME, GOAL_QOS, GOAL_STATUS_QOS  # noqa: E402,F401


@dataclass
class ActiveGoal:
    """The goal being checked against the constraints: its trajectory times and final point."""

    id: int
    start_ns: int
    tau_start: float
    tau_end: float
    final: np.ndarray
    end_ns: int | None = None   # the state stamp at which trajectory time passed the end


class TrajectoryPublisher:
    def __init__(self, node: Node) -> None:
        self.node = node
        declare_parameters(node, 'trajectory_publisher')
        params = node_params(node, 'trajectory_publisher')
        # warnings about messages are throttled in sim time (ros/logs.py says why)
        self.warn = Throttle(node.get_logger(), lambda: node.get_clock().now().nanoseconds,
                             float(params['warning_period']))
        model = build_model(params)
        case = str(params['case']) or None   # declared and checked by node_params, as all below
        self.trajectory = build_trajectory(params, model, case)
        self.plan = Plan(self.trajectory)   # the built-in case, then any goals
        self.joints = list(model.joint_names)
        warm_up(self.joints)  # before the first state: the receive path's one-off start-up cost
        self.period = period_ns(float(schema.value(params, 'plant.rate_hz')))   # not declared here
        self.lookahead = float(params['lookahead'])
        if self.lookahead * 1e9 / self.period > SETPOINT_QOS.depth / 2:
            # a burst deeper than the subscribers' history would push out setpoints not yet taken
            raise ConfigError(f'lookahead: {self.lookahead} s is more than '
                              f'{SETPOINT_QOS.depth // 2} setpoints ahead (half the setpoint history depth)')
        self.poll_period = float(params['poll_period'])
        if not 0 <= self.poll_period <= self.lookahead / 4:
            raise ConfigError(f'poll_period: must be >= 0 s and at most a quarter of lookahead '
                              f'({self.lookahead / 4:g} s), got {self.poll_period}')
        self.delay_steps = int(round(float(params['start_delay']) * 1e9 / self.period))
        self.ramp = float(params['resume_ramp'])
        self.resume_delay = float(params['resume_delay'])
        if not (np.isfinite(self.resume_delay)
                and 2 * self.poll_period <= self.resume_delay < self.lookahead):
            raise ConfigError(f'resume_delay: must be at least 2 poll periods ({2 * self.poll_period:g} s) '
                              f'and less than lookahead ({self.lookahead:g} s), got {self.resume_delay}')
        self.estimate = estimate_model(params, model)   # the model torque's model: goals are checked on it
        law = build_law(params, self.estimate)
        want_effort = bool(params['publish_effort']) or isinstance(law, FeedForward)
        self.model_torque = None
        if isinstance(law, FeedForward):
            self.model_torque = law.model_torque
        elif want_effort:
            est = law.model
            self.model_torque = lambda sp: est.inverse_dynamics(sp.q, sp.qd, sp.qdd)
        self.goal_time_ns = int(float(params['constraints']['goal_time']) * 1e9)
        self.stopped_velocity = float(params['constraints']['stopped_velocity_tolerance'])
        self.goal_tol = self._tolerances(params, 'constraints.goal_tolerance')
        self.path_tol = self._tolerances(params, 'constraints.path_tolerance')
        self.stats_file = str(params['stats_file'])
        self.status_pub = node.create_publisher(DiagnosticStatus, '~/goal_status', GOAL_STATUS_QOS)
        self.pub = node.create_publisher(JointTrajectory, SETPOINT_NAME, SETPOINT_QOS)
        # Only the newest valid state matters (its stamp sets the horizon). Raw and deep: a flood cannot
        # push every state out between two polls, and only the newest few are deserialised (take_newest).
        self.inbox: list[bytes] = []  # serialized states taken since the last take_newest
        sub = node.create_subscription(JointState, STATE_NAME, self.on_raw_state, STATE_SUB_QOS, raw=True)
        node.create_subscription(DiagnosticArray, FEED_HOLD_TOPIC, self.on_feed_hold, FEED_HOLD_QOS)
        # not among the ready subscriptions: nobody need send a goal
        # raw: a goal's size is checked before rclpy converts it (MAX_GOAL_BYTES), and a flood's rate first
        node.create_subscription(JointTrajectory, GOAL_NAME, self.on_goal, GOAL_QOS, raw=True)
        self.goal_rate = GoalRate(float(params['goal_min_period']))
        self.check_every_state = bool(np.any(self.path_tol > 0) or np.any(self.goal_tol > 0)
                                      or self.goal_time_ns)
        wait_for = int(params['wait_for_setpoint_subscribers'])
        self.live = LiveParameters.none_live(node, 'trajectory_publisher')   # nothing here is live
        self.ready = ReadyAnnouncer(node, [sub], bool(params['announce_ready']),
                                    [(self.pub, wait_for)])
        self.t0: int | None = None
        self.clock: TrajectoryClock | None = None
        self.newest = 0
        self.newest_msg: JointState | None = None
        self.lockstep = bool(node.get_parameter('use_sim_time').value)
        self.polled: int | None = None   # the newest state at the last top-up (lockstep's lead)
        self.max_lead_ns = max(min(SETPOINT_SUB_QOS.depth // 2 * self.period, LOCKSTEP_MAX_LEAD_NS),
                               int(self.lookahead * 1e9))
        self.active: ActiveGoal | None = None
        self.goal_ids = 0
        self.next_k = 0
        self.counts = {'setpoints': 0, 'setpoint_messages': 0, 'feed_holds': 0, 'resumes': 0, 'resent': 0,
                       'rejected_feed_holds': 0,
                       'implausible_states': 0,
                       'skipped_setpoints': 0,
                       'goals': 0, 'rejected_goals': 0, 'succeeded_goals': 0, 'aborted_goals': 0,
                       'failed_goals': 0, 'rejected_states': 0}
        self.window = Window()
        self.diagnostics = Diagnostics(node, self.health, [
            Threshold('feed_hold', 0, 0.5), Threshold('rejected_goals', 0, 100),
            Threshold('implausible_states', 0, 100), Threshold('rejected_feed_holds', 0, 100)])

    def health(self) -> dict[str, Any]:
        """/diagnostics figures: counts over the last period (wall); a feed hold is an ERROR while on."""
        w, c = self.window, self.counts
        w.tick()
        out: dict[str, Any] = {'setpoint_rate_hz': w.rate('setpoints', self.counts['setpoints']),
                               'feed_hold': int(self.clock is not None and self.clock.held),
                               'goal_active': int(self.active is not None)}
        for key in ('rejected_goals', 'implausible_states', 'rejected_feed_holds'):
            out[key] = w.delta(key, c[key])
        return out

    def _tolerances(self, params: Any, name: str) -> np.ndarray:
        tol = float_list(params, name)
        if tol.shape == (1,) and tol[0] == 0.0:
            return np.zeros(len(self.joints))
        if tol.shape != (len(self.joints),) or np.any(tol < 0):
            raise ConfigError(f'{name}: expected {len(self.joints)} values >= 0 '
                              f'(model order {self.joints}) or [0.0], got {tol.tolist()}')
        return tol

    def setpoint(self, k: int) -> Setpoint:
        assert self.t0 is not None and self.clock is not None
        sp = self.clock.sample(self.plan, self.t0 + k * self.period)
        if self.model_torque is not None:
            sp = Setpoint(sp.t, sp.q, sp.qd, sp.qdd, self.model_torque(sp))
        return sp

    def on_raw_state(self, raw: bytes) -> None:
        self.inbox.append(raw)
        if self.t0 is None:  # the first state starts the stream at once
            self.take_newest()

    def take_newest(self) -> None:
        """Act on the newest valid, plausible state taken since the last call; older ones are dropped
        unread (as the depth-1 queue of before did), the rejected ones counted. With constraints and
        a goal running, every state is read instead, and each plausible one is judged in order."""
        inbox, self.inbox = self.inbox, []
        if self.check_every_state and self.active is not None:
            states = [m for m in map(self.receive, inbox) if m is not None and self.plausible(m)]
            for msg in states:
                self.check_goal(msg)
            inbox = []
            for msg in reversed(states):
                if self.on_state(msg):
                    return
        for raw in reversed(inbox):
            msg = self.receive(raw)
            if msg is not None and self.on_state(msg):
                return

    def receive(self, raw: bytes) -> JointState | None:
        """A serialized state, checked (None, counted and logged, when it is not valid)."""
        try:
            return receive_joint_state(raw, self.joints)[0]
        except InputError as exc:
            self.counts['rejected_states'] += 1
            self.warn.warning('state', f'JointState ignored: {exc}')
            return None

    def plausible(self, msg: JointState) -> bool:
        """False (counted) for a stamp before the start or far after the newest state: it would
        stream setpoints towards a far horizon, or judge a goal at a time that has not come."""
        ns = stamp_ns(msg.header.stamp)
        if self.t0 is None or self.t0 <= ns <= self.newest + MAX_STATE_JUMP_NS:
            return True
        self.counts['implausible_states'] += 1
        self.warn.warning(
            'state stamp',
            f'state stamped t={ns / 1e9:.3f} s ignored: before the start (t0={self.t0 / 1e9:.3f} s) '
            f'or more than {MAX_STATE_JUMP_NS // 1_000_000_000} s after the newest state')
        return False

    def on_state(self, msg: JointState) -> bool:
        """Take the state's stamp as the newest; False (counted) if it is implausible."""
        if not self.plausible(msg):
            return False
        ns = stamp_ns(msg.header.stamp)
        if self.t0 is None:
            self.t0 = ns
            self.clock = TrajectoryClock(ns, self.delay_steps * self.period, self.ramp)
            self.node.get_logger().info(
                f'trajectory starts at t0={ns / 1e9:.3f} s + {self.delay_steps} steps, '
                f'{self.trajectory.duration:.3f} s long')
        if ns >= self.newest:
            self.newest, self.newest_msg = ns, msg
        return True

    def on_feed_hold(self, msg: DiagnosticArray) -> None:
        try:
            held, since, until = parse_feed_hold(msg)
        except InputError as exc:
            self.counts['rejected_feed_holds'] += 1
            self.warn.warning('feed hold', f'feed_hold message ignored: {exc}')
            return
        if self.clock is None or self.t0 is None or since < self.t0:
            return  # not streaming yet, or about an earlier run
        log = self.node.get_logger()
        if not self.clock.held or held:
            if not self.clock.held:
                self.counts['feed_holds'] += 1
                log.warning(f'feed hold from t={since / 1e9:.3f} s: trajectory time stands still')
            self.clock.hold(since)
            self.resend(since)
        if not held:
            start = max(until or since, self.newest) + int(self.resume_delay * 1e9)
            self.counts['resumes'] += 1
            self.clock.resume(start)
            log.info(f'feed hold released at t={(until or since) / 1e9:.3f} s: trajectory resumes at '
                     f't={start / 1e9:.3f} s over a {self.ramp:g} s ramp')
            self.resend(start)

    def on_goal(self, raw: bytes) -> None:
        """Take a serialized goal: at most one per goal_min_period of state time, at most MAX_GOAL_BYTES
        (then MAX_GOAL_POINTS), so the checks below stay short on the stream's thread."""
        self.goal_ids += 1
        tag = {'tag': t} if (t := goal_tag(raw)) else {}   # echoed in the goal's first event
        self.take_newest()  # "now" is the newest state taken so far, not the one of the last poll
        try:
            too_soon = self.goal_rate.take(self.newest)
            if too_soon is not None:
                raise InputError(too_soon)
            stamp, goal = goal_from_raw(raw, self.joints)
            if self.clock is None:
                raise InputError('no joint state yet (a goal starts from the streamed setpoint)')
            start = self.newest if stamp == 0 else stamp
            end = start + int(round(goal.duration * 1e9))
            if stamp != 0 and end < self.newest:
                raise InputError(f'goal ends in the past: start t={stamp / 1e9:.3f} s + {goal.duration:g} s '
                                 f'is before the newest state t={self.newest / 1e9:.3f} s')
            tau = self.clock.at(start)[0]
            spline = JointSpline(self.plan.sample(tau), goal)
            check_limits(spline, self.estimate, self.period / 1e9, start / 1e9)   # ValueError: one line
        except ValueError as exc:   # InputError included
            self.counts['rejected_goals'] += 1
            self.warn.warning('goal', f'goal rejected, the running trajectory continues: {exc}')
            self.status(self.goal_ids, 'rejected', DiagnosticStatus.WARN, str(exc), **tag)
            return
        self.plan.replace(tau, spline)
        self.counts['goals'] += 1
        if self.active is not None:
            self.status(self.active.id, 'preempted', DiagnosticStatus.WARN,
                        f'replaced by goal {self.goal_ids}')
        self.active = ActiveGoal(self.goal_ids, start, tau, tau + spline.duration, spline.final.copy())
        self.status(self.goal_ids, 'accepted', DiagnosticStatus.OK, f'{len(goal.points)} points',
                    start_ns=start, end_ns=end, **tag)
        names = [self.joints[j] for j in goal.joints]
        n = len(goal.points)
        self.node.get_logger().info(
            f'goal accepted: {n} point{"s" if n > 1 else ""} for {names} from t={start / 1e9:.3f} s to '
            f't={end / 1e9:.3f} s ({"now" if stamp == 0 else "its stamp"}; '
            f'{"/".join(goal_kinds(self.plan))}), '
            'replacing the rest')
        self.resend(max(start, self.newest))

    def status(self, goal: int, state: str, level: bytes, text: str, **values: Any) -> None:
        self.status_pub.publish(goal_status_msg(goal, state, level, text, values))

    def check_goal(self, msg: JointState | None) -> None:
        """The active goal against the constraints at a state (JTC's tolerance checks)."""
        g = self.active
        if g is None or msg is None or self.clock is None:
            return
        ns = stamp_ns(msg.header.stamp)
        tau, rate, _ = self.clock.at(ns)
        if ns < g.start_ns or tau < g.tau_start:
            return  # a state from before the goal (a batch, or trajectory time held at the start)
        try:
            q, qd = joint_state_arrays(msg, self.joints)
        except InputError:
            return  # the controller says why; nothing to judge here
        if tau < g.tau_end:
            if rate == 0.0:
                return  # feed hold: the plant's safe action has the arm, not the trajectory
            err = q - self.clock.sample(self.plan, ns).q
            bad = (self.path_tol > 0) & (np.abs(err) > self.path_tol)
            if np.any(bad):
                self.hold(ns, q)
                j = int(np.argmax(bad))
                self.finish(g, 'aborted', 'aborted_goals', f'path tolerance violated at t={ns / 1e9:.3f} s: '
                            f'{self.joints[j]} is {err[j]:+.4g} from its setpoint (tolerance '
                            f'{self.path_tol[j]:g}); '
                            'holding position', ns, err)
            return
        if g.end_ns is None:
            g.end_ns = ns - int(round((tau - g.tau_end) * 1e9 / max(rate, 1e-9))) if rate > 0 else ns
        err = q - g.final
        at_goal = np.all((self.goal_tol == 0) | (np.abs(err) <= self.goal_tol))
        stopped = self.stopped_velocity == 0 or np.all(np.abs(qd) <= self.stopped_velocity)
        if at_goal and stopped:
            self.finish(g, 'succeeded', 'succeeded_goals', f'within tolerance at t={ns / 1e9:.3f} s', ns, err)
        elif self.goal_time_ns and ns > g.end_ns + self.goal_time_ns:
            what = 'goal tolerance' if not at_goal else 'stopped velocity tolerance'
            self.finish(g, 'failed', 'failed_goals',
                        f'{what} violated {self.goal_time_ns / 1e9:g} s after the end '
                        f'(t={ns / 1e9:.3f} s): error {np.round(err, 6).tolist()}, velocity '
                        f'{np.round(qd, 6).tolist()}', ns, err)

    def finish(self, g: ActiveGoal, state: str, count: str, text: str, ns: int, err: np.ndarray) -> None:
        self.active = None
        self.counts[count] += 1
        line = capped(f'goal {g.id} {state}: {text}')
        if state == 'succeeded':   # one severity per call site (rclpy refuses a change)
            self.node.get_logger().info(line)
        else:
            self.node.get_logger().error(line)
        self.status(g.id, state, DiagnosticStatus.OK if state == 'succeeded' else DiagnosticStatus.ERROR,
                    text,
                    stamp_ns=ns, error=err.tolist())

    def hold(self, ns: int, q: np.ndarray) -> None:
        """From stamp ns on, hold the measured position q at rest (JTC's hold on a path violation)."""
        assert self.clock is not None
        tau = self.clock.at(ns)[0]
        n = len(self.joints)
        here = JointGoal.checked(range(n), n, [Waypoint(0.0, q, np.zeros(n), np.zeros(n))])
        self.plan.replace(tau, JointSpline(self.plan.sample(tau), here))
        self.resend(max(ns, self.newest))   # a batch may hold newer states: theirs are answered already

    def publish(self, first: int, end: int) -> None:
        """Setpoints first to end - 1 of the control grid, each for the time it is stamped with: in
        lockstep in messages of at most MAX_SETPOINT_POINTS points (no deadline there, and the
        CPU is the limit); in realtime one a message, since the controller takes a message whole
        between two states (docs/timing.md has the measurement)."""
        assert self.t0 is not None
        batch = MAX_SETPOINT_POINTS if self.lockstep else 1
        for a in range(first, end, batch):
            ks = range(a, min(a + batch, end))
            msg = setpoints_msg(self.joints, [(self.t0 + k * self.period, self.setpoint(k)) for k in ks])
            publish_counted(self.pub, msg, self.counts, 'setpoint_messages')
            self.counts['setpoints'] += len(ks)

    def resend(self, from_ns: int) -> None:
        """Publish again every setpoint already sent for a stamp >= from_ns
        (the controller keeps the newest)."""
        assert self.t0 is not None
        first = max(0, -(-(from_ns - self.t0) // self.period))  # ceiling: the first grid stamp >= from_ns
        self.publish(first, self.next_k)
        self.counts['resent'] += max(0, self.next_k - first)

    def top_up(self) -> None:
        if self.t0 is None:
            return
        lead = int(self.lookahead * 1e9)
        if self.lockstep:
            lead = stream_lead(lead, self.newest, self.polled, self.max_lead_ns)
            self.polled = self.newest
        horizon = self.newest + lead
        at_newest = (self.newest - self.t0) // self.period   # the grid point at or before the newest state
        if at_newest > self.next_k:
            # the newest state is ahead of the stream (a starved publisher, or a stamp up to
            # MAX_STATE_JUMP ahead): setpoints behind it serve no state; a 10 s jump streamed
            # 2000 at once, beyond the 1000-deep history. Never in lockstep, where the stream leads.
            self.counts['skipped_setpoints'] += at_newest - self.next_k
            self.next_k = at_newest
        end = max(self.next_k, (horizon - self.t0) // self.period + 1)   # the grid stamps <= horizon
        self.publish(self.next_k, end)
        self.next_k = end

    def spin(self, spinner: Any) -> int:
        while True:
            self.ready.poll()
            if self.t0 is None or not self.poll_period:
                spinner.spin_once(timeout_sec=0.1)
            else:
                spinner.sleep(self.poll_period)   # services answered meanwhile
                spinner.drain(timeout_sec=0.0)
            self.take_newest()
            if not self.check_every_state:
                self.check_goal(self.newest_msg)
            self.top_up()

    def close(self) -> None:
        # the start hold and trajectory time 0, for the report's trajectory-time axis
        t0 = None if self.clock is None else self.clock.t0_ns
        write_stats(self.stats_file, dict(self.counts, t0_ns=t0,
                                          start_delay_s=self.delay_steps * self.period / 1e9))


def stream_lead(lookahead_ns: int, newest_ns: int, polled_ns: int | None, max_lead_ns: int) -> int:
    """Lockstep's lead of the setpoint stream over the newest state: `lookahead`, or
    LOCKSTEP_LEAD_POLLS times the sim time since the last top-up (`polled_ns`, None at the first)
    if that is longer, at most max_lead_ns."""
    if polled_ns is None:
        return lookahead_ns
    return min(max(lookahead_ns, LOCKSTEP_LEAD_POLLS * (newest_ns - polled_ns)), max_lead_ns)


def goal_kinds(plan: Plan) -> list[str]:
    """The newest goal's segment kinds, run-length coded for a log line (e.g. ['quintic x3'])."""
    kinds = getattr(plan.goals[-1], 'kinds', [])
    out: list[str] = []
    for k in kinds:
        if out and out[-1].split(' x')[0] == k:
            name, _, n = out[-1].partition(' x')
            out[-1] = f'{name} x{int(n or 1) + 1}'
        else:
            out.append(k)
    return out


def main(args: list[str] | None = None) -> int:
    return run('trajectory_publisher', TrajectoryPublisher, args)


if __name__ == '__main__':
    raise SystemExit(main())

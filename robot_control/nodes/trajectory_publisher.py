"""trajectory_publisher: streams the desired trajectory as one-point JointTrajectory messages.

Trajectory time 0 is the stamp of the first /joint_states message it sees, so the same node
serves lockstep (sim time from 0) and realtime runs (the plant waits for the command for its
first state, so that is state 0). During `start_delay` the start point is held with zero
velocity and acceleration, a setpoint an arm at rest can meet.

Feed hold: when the plant reports on `feed_hold` that it is in its safe action, trajectory
time stands still from that state on (the held setpoints are re-sent over the stream's
horizon); when it is released, trajectory time ramps back to full rate (`resume_ramp` s,
starting `resume_delay` s after the newest state, so the re-sent setpoints are in place
before they are needed): the arm resumes from where it stopped, not where it would be. Setpoints are on the control grid
t0 + k * period and are published `lookahead` seconds ahead of the newest state, so the
controller never waits on it. With the feed-forward law, `effort` carries the model torque
along the desired trajectory, computed here, off the feedback loop.

Off the feedback loop, it need not wake for every state: once streaming, it wakes every
`poll_period` seconds of wall time, takes what is queued (only the newest state matters)
and tops the stream up to the horizon in one burst. Before the first state it waits on it,
so the first setpoints follow the first state at once.
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np
from rclpy.node import Node
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from robot_control.config import build_law, build_model, build_trajectory, estimate_model, param
from robot_control.control import FeedForward
from robot_control.nodes.logs import Throttle
from robot_control.nodes.messages import (
    InputError, parse_feed_hold, receive_joint_state, setpoint_msg, stamp_ns, warm_up
)
from robot_control.nodes.names import (
    FEED_HOLD_QOS, FEED_HOLD_TOPIC, SETPOINT_QOS, SETPOINT_NAME, STATE_SUB_QOS, STATE_NAME
)
from robot_control.nodes.params import declare, node_params
from robot_control.nodes.spin import ReadyAnnouncer, run, write_stats
from robot_control.simulate import period_ns
from robot_control.trajectory import Setpoint, TrajectoryClock
from robot_control.validation import ConfigError


#: A state stamped further than this after the newest one is not believed (a plant stall is seconds).
MAX_STATE_JUMP_NS = 10_000_000_000


class TrajectoryPublisher:
    def __init__(self, node: Node) -> None:
        self.node = node
        # warnings about messages are throttled in sim time (nodes/logs.py says why)
        self.warn = Throttle(node.get_logger(), lambda: node.get_clock().now().nanoseconds)
        declare(node, 'case')
        declare(node, 'lookahead')
        declare(node, 'start_delay')
        declare(node, 'publish_effort')
        declare(node, 'poll_period')
        declare(node, 'resume_ramp')
        declare(node, 'resume_delay')
        declare(node, 'stats_file')
        declare(node, 'announce_ready')
        declare(node, 'wait_for_setpoint_subscribers')
        params = node_params(node, 'trajectory_publisher')
        model = build_model(params)
        case = str(param(params, 'case', '', str)) or None
        self.trajectory = build_trajectory(params, model, case)
        self.joints = list(model.joint_names)
        warm_up(self.joints)  # before the first state: the receive path's one-off start-up cost
        rate = float(param(params, 'plant.rate_hz', 200.0, (int, float)))
        if not (np.isfinite(rate) and rate > 0):
            raise ConfigError(f'plant.rate_hz: must be > 0, got {rate}')
        self.period = period_ns(rate)
        self.lookahead = float(param(params, 'lookahead', 0.2, (int, float)))
        if not self.lookahead > 0:
            raise ConfigError(f'lookahead: must be > 0, got {self.lookahead}')
        if self.lookahead * 1e9 / self.period > SETPOINT_QOS.depth / 2:
            # a burst deeper than the subscribers' history would push out setpoints not yet taken
            raise ConfigError(f'lookahead: {self.lookahead} s is more than {SETPOINT_QOS.depth // 2} setpoints '
                              f'ahead (half the setpoint history depth)')
        self.poll_period = float(param(params, 'poll_period', 0.01, (int, float)))
        if not 0 <= self.poll_period <= self.lookahead / 4:
            raise ConfigError(f'poll_period: must be >= 0 s and at most a quarter of lookahead '
                              f'({self.lookahead / 4:g} s), got {self.poll_period}')
        delay = float(param(params, 'start_delay', 0.0, (int, float)))
        if not delay >= 0:
            raise ConfigError(f'start_delay: must be >= 0, got {delay}')
        self.delay_steps = int(round(delay * 1e9 / self.period))
        self.ramp = float(param(params, 'resume_ramp', 0.5, (int, float)))
        self.resume_delay = float(param(params, 'resume_delay', 0.05, (int, float)))
        if not (np.isfinite(self.ramp) and self.ramp > 0):
            raise ConfigError(f'resume_ramp: must be > 0, got {self.ramp}')
        if not (np.isfinite(self.resume_delay) and 2 * self.poll_period <= self.resume_delay < self.lookahead):
            raise ConfigError(f'resume_delay: must be at least 2 poll periods ({2 * self.poll_period:g} s) and '
                              f'less than lookahead ({self.lookahead:g} s), got {self.resume_delay}')
        law = build_law(params, estimate_model(params, model))
        want_effort = bool(param(params, 'publish_effort', False, bool)) or isinstance(law, FeedForward)
        self.model_torque = None
        if isinstance(law, FeedForward):
            self.model_torque = law.model_torque
        elif want_effort:
            est = law.model
            self.model_torque = lambda sp: est.inverse_dynamics(sp.q, sp.qd, sp.qdd)
        self.stats_file = str(param(params, 'stats_file', '', str))
        self.pub = node.create_publisher(JointTrajectory, SETPOINT_NAME, SETPOINT_QOS)
        # Only the newest valid state matters (its stamp sets the horizon). Raw and deep: a flood cannot
        # push every state out between two polls, and only the newest few are deserialised (take_newest).
        self.inbox: list[bytes] = []  # serialized states taken since the last take_newest
        sub = node.create_subscription(JointState, STATE_NAME, self.on_raw_state, STATE_SUB_QOS, raw=True)
        node.create_subscription(DiagnosticArray, FEED_HOLD_TOPIC, self.on_feed_hold, FEED_HOLD_QOS)
        wait_for = int(param(params, 'wait_for_setpoint_subscribers', 0, int))
        self.ready = ReadyAnnouncer(node, [sub], bool(param(params, 'announce_ready', False, bool)),
                                    [(self.pub, wait_for)])
        self.t0: int | None = None
        self.clock: TrajectoryClock | None = None
        self.newest = 0
        self.next_k = 0
        self.published = 0
        self.counts = {'feed_holds': 0, 'resumes': 0, 'resent': 0, 'rejected_feed_holds': 0, 'implausible_states': 0,
                       'rejected_states': 0}

    def setpoint(self, k: int) -> Setpoint:
        assert self.t0 is not None and self.clock is not None
        sp = self.clock.sample(self.trajectory, self.t0 + k * self.period)
        if self.model_torque is not None:
            sp = Setpoint(sp.t, sp.q, sp.qd, sp.qdd, self.model_torque(sp))
        return sp

    def on_raw_state(self, raw: bytes) -> None:
        self.inbox.append(raw)
        if self.t0 is None:  # the first state starts the stream at once
            self.take_newest()

    def take_newest(self) -> None:
        """Act on the newest valid, plausible state taken since the last call; older ones are dropped
        unread (as the depth-1 queue of before did), the rejected ones counted."""
        inbox, self.inbox = self.inbox, []
        for raw in reversed(inbox):
            try:
                msg = receive_joint_state(raw, self.joints)[0]
            except InputError as exc:
                self.counts['rejected_states'] += 1
                self.warn.warning('state', f'JointState ignored: {exc}')
                continue
            if self.on_state(msg):
                return

    def on_state(self, msg: JointState) -> bool:
        """Take the state's stamp as the newest; False (counted) if it is implausible."""
        ns = stamp_ns(msg.header.stamp)
        if self.t0 is not None and not self.t0 <= ns <= self.newest + MAX_STATE_JUMP_NS:
            # a stamp before the start or decades ahead would stream towards a far horizon
            self.counts['implausible_states'] += 1
            self.warn.warning(
                'state stamp', f'state stamped t={ns / 1e9:.3f} s ignored: before the start (t0={self.t0 / 1e9:.3f} s) '
                f'or more than {MAX_STATE_JUMP_NS // 1_000_000_000} s after the newest state')
            return False
        if self.t0 is None:
            self.t0 = ns
            self.clock = TrajectoryClock(ns, self.delay_steps * self.period, self.ramp)
            self.node.get_logger().info(f'trajectory starts at t0={ns / 1e9:.3f} s + {self.delay_steps} steps, '
                                        f'{self.trajectory.duration:.3f} s long')
        self.newest = max(self.newest, ns)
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

    def publish(self, k: int) -> None:
        """Setpoint k of the control grid, stamped with the time it is for."""
        assert self.t0 is not None
        self.pub.publish(setpoint_msg(self.t0 + k * self.period, self.joints, self.setpoint(k)))
        self.published += 1

    def resend(self, from_ns: int) -> None:
        """Publish again every setpoint already sent for a stamp >= from_ns (the controller keeps the newest)."""
        assert self.t0 is not None
        first = max(0, -(-(from_ns - self.t0) // self.period))  # ceiling: the first grid stamp >= from_ns
        for k in range(first, self.next_k):
            self.publish(k)
            self.counts['resent'] += 1

    def top_up(self) -> None:
        if self.t0 is None:
            return
        horizon = self.newest + int(self.lookahead * 1e9)
        while self.t0 + self.next_k * self.period <= horizon:
            self.publish(self.next_k)
            self.next_k += 1

    def spin(self, spinner: Any) -> int:
        while True:
            self.ready.poll()
            if self.t0 is None or not self.poll_period:
                spinner.spin_once(timeout_sec=0.1)
            else:
                time.sleep(self.poll_period)
                spinner.drain(timeout_sec=0.0)
            self.take_newest()
            self.top_up()

    def close(self) -> None:
        write_stats(self.stats_file, dict(self.counts, setpoints=self.published))


def main(args: list[str] | None = None) -> int:
    return run('trajectory_publisher', TrajectoryPublisher, args)


if __name__ == '__main__':
    raise SystemExit(main())

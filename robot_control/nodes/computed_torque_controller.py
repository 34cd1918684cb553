"""computed_torque_controller: one effort command for each JointState, by a core control law.

Subscribes /joint_states and /desired_trajectory; publishes std_msgs/Float64MultiArray on
/effort_controller/commands (its first layout dimension names the state it answers,
`state_stamp_ns=<stamp>`), ~/tracking_error (sensor_msgs/JointState: e, e', the command) and
~/controller_state, stamped with the state's stamp. Servo laws publish the position reference
theta_d* on /position_controller/commands instead: here, so each answers a state and lockstep
pairs it as it pairs efforts (docs/servo.md). On a bad or unmatched message it sends nothing:
the plant applies its own timeout action (docs/safety.md).

A managed (lifecycle) node, as ros2_control's controllers: it answers only while active; on
activation it starts from the measured state and blends into the setpoints, never answering a
state the controller before it may have answered, and only one controller is active per
command interface (a latched claim topic; docs/lifecycle.md). The law and gains are live,
checked by the start-up rules; other nodes' parameters are let through (docs/architecture.md).
"""
from __future__ import annotations

import bisect
import collections
import time
from typing import Any

import numpy as np
from rclpy._rclpy_pybind11 import RCLError
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, Header
from trajectory_msgs.msg import JointTrajectory

from robot_control.core.stats import StreamingStats
from robot_control.core.trajectory import Setpoint
from robot_control.core.validation import ConfigError
from robot_control.params import schema
from robot_control.params.config import (
    build_law,
    build_model,
    check_law_mode,
    check_sampled_stability,
    estimate_model,
    plant_mode,
    with_changes,
)
from robot_control.ros.diagnostics import Diagnostics, Threshold, Window
from robot_control.ros.live_params import LiveParameters
from robot_control.ros.logs import Throttle
from robot_control.ros.messages import (
    InputError,
    command_msg,
    controller_state_msg,
    joint_state_msg,
    ns_stamp,
    receive_command,
    receive_setpoints,
    receive_state,
    stamp_ns,
    warm_up,
)
from robot_control.ros.names import (
    CLAIM_HEARTBEAT,
    CLAIM_LEASE,
    CLAIM_QOS,
    CLAIM_SUB_QOS,
    COMMAND_PUB_QOS,
    COMMAND_SUB_QOS,
    SETPOINT_NAME,
    SETPOINT_SUB_QOS,
    STATE_NAME,
    STATE_PUB_QOS,
    STATE_SUB_QOS,
    claim_name,
    claim_refusal,
    command_name,
)
from robot_control.ros.node_params import declare_parameters, node_params
from robot_control.ros.spin import ReadyAnnouncer, percentiles, publish_counted, run, write_stats

#: After an activation, the state seen last is answered only if no newer one comes within this (s, wall).
ACTIVATION_GRACE = 0.05
#: Lockstep, after an activation: how long (s, wall) to wait at most for our reader of the command
#: topic to catch up with the states (a command for the state before the pending one seen)
ACTIVATION_CATCH_UP = 0.5
#: Realtime, after an activation: a state stamped this little (ns) before it was taken before
#: (skipped); beyond, the plant's clock is another time base and the rule does not apply
ACTIVATION_CLOCK_BOUND_NS = 1_000_000_000
#: An activation that finds a live claim by another controller waits this long (s, wall) for its
#: release to come (a --switch-from: the release may still be on its way) before it is refused
CLAIM_SETTLE = 0.3
#: An activation first waits up to this long (s, wall) to hear from every claim publisher the
#: graph shows: a latched claim reaches a reader only once the two have matched, which on a
#: loaded machine took over a second. Every controller latches a release at start-up, so this
#: wait is short unless a claimant is really unheard.
CLAIM_DISCOVERY = 5.0
#: A lifecycle activation within this long (s, wall) of the node's start waits until then first:
#: before it, the others may not be discovered at all (seen: an activation 0.1 s after the start
#: heard neither the active controller's claim nor its commands, and went through).
DISCOVERY_AGE = 2.0
#: A joint with a finite velocity limit may move this many times its limit in one period (the
#: limits are counted, not enforced: a law may exceed them); beyond, a state is refused
JUMP_MARGIN = 10.0
#: How many accepted state stamps are remembered (a stamp is answered at most once)
SEEN_STAMPS = 1024
#: An active controller that took states but sent no command for this long (s, wall) logs what
#: it waits for (the pending state, its setpoints, its readers), then again every SILENCE_REPEAT_S
#: (s, wall) while it lasts: in lockstep a stalled loop stops sim time, which warnings are throttled in
SILENCE_S, SILENCE_REPEAT_S = 1.0, 10.0


def jump_bound(velocity_limits: np.ndarray, max_state_jump: float, period_s: float) -> np.ndarray:
    """Per joint, the largest position change (rad) accepted between states one period apart."""
    v = np.asarray(velocity_limits, dtype=float)
    finite = np.isfinite(v) & (v > 0)
    return np.where(finite, JUMP_MARGIN * np.where(finite, v, 0.0) * period_s, max_state_jump)


def blend(tau: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Quintic Hermite fades over tau in [0, 1]: h0 (1 -> 0) for a position offset and h1 (slope 1 at 0)
    for a velocity offset, each as (value, d/dtau, d2/dtau2); zero slope and curvature at both ends
    otherwise, all zero beyond 1."""
    if tau >= 1.0:
        return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    t = max(tau, 0.0)
    h0 = (1 - 10 * t ** 3 + 15 * t ** 4 - 6 * t ** 5, -30 * t ** 2 + 60 * t ** 3 - 30 * t ** 4,
          -60 * t + 180 * t ** 2 - 120 * t ** 3)
    h1 = (t - 6 * t ** 3 + 8 * t ** 4 - 3 * t ** 5, 1 - 18 * t ** 2 + 32 * t ** 3 - 15 * t ** 4,
          -36 * t + 96 * t ** 2 - 60 * t ** 3)
    return h0, h1


class ControllerNode(LifecycleNode):
    """The managed node: its transitions go to the adapter (ComputedTorqueController), logged."""

    adapter: Any = None

    def _transition(self, what: str, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            ok = self.adapter is not None and getattr(self.adapter, f'on_{what}')()
        except Exception as exc:  # rclpy would turn it into a silent ERROR: say why, in one line
            self.get_logger().error(f'{what} failed: {type(exc).__name__}: {str(exc).splitlines()[0][:300]}')
            return TransitionCallbackReturn.FAILURE
        return TransitionCallbackReturn.SUCCESS if ok else TransitionCallbackReturn.FAILURE

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._transition('configure', state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._transition('activate', state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._transition('deactivate', state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._transition('cleanup', state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._transition('shutdown', state)


class ComputedTorqueController:
    def __init__(self, node: Node) -> None:
        self.node = node
        declare_parameters(node, 'computed_torque_controller')
        params = node_params(node, 'computed_torque_controller')
        # warnings about messages are throttled in sim time (ros/logs.py says why)
        self.warn = Throttle(node.get_logger(), lambda: node.get_clock().now().nanoseconds,
                             float(params['warning_period']))
        self.params = params
        self.true_model = true_model = build_model(params)
        self.model = estimate_model(params, true_model)
        self.law = build_law(params, self.model)
        self.rate_hz = float(schema.value(params, 'plant.rate_hz'))   # the stack's rate; not declared here
        self.note_unstable(check_sampled_stability(params, self.law, self.rate_hz))
        self.mode = plant_mode(params)
        check_law_mode(self.law.name, self.mode)
        self.retired_saturations = 0  # saturations of the laws that live parameter changes replaced
        self.joints = list(self.model.joint_names)
        warm_up(self.joints)  # before the first state: the receive path's one-off start-up cost
        # declared (parameters.yaml gives the defaults) and checked (type, range) by node_params
        self.wait_for = int(params['wait_for_subscribers'])
        self.wait_for_err = int(params['wait_for_tracking_subscribers'])
        self.setpoint_timeout_ns = int(float(params['setpoint_timeout']) * 1e9)
        self.max_setpoints = int(params['max_setpoints'])
        self.max_ahead_ns = int(float(params['max_setpoint_ahead']) * 1e9)
        self.newest_state: int | None = None
        # a stamp is taken at most once; a position jump beyond what the arm can do is refused
        self.seen: set[int] = set()
        self.seen_order: collections.deque[int] = collections.deque()
        self.last_state: tuple[int, np.ndarray] | None = None   # (stamp, q) of the last accepted
        self.jump_bound = jump_bound(self.model.velocity_limits,
                                     float(params['max_state_jump']), 1.0 / self.rate_hz)
        self.stats_file = str(params['stats_file'])
        self.cmd_pub = node.create_publisher(Float64MultiArray, command_name(self.mode), COMMAND_PUB_QOS)
        self.err_pub = node.create_publisher(JointState, '~/tracking_error', STATE_PUB_QOS)
        self.state_pub = node.create_publisher(JointTrajectory, '~/controller_state', STATE_PUB_QOS)
        # adaptive_computed_torque: its parameter estimate after each command (identify's layout)
        self.estimate_pub = node.create_publisher(Float64MultiArray, '~/parameter_estimate', STATE_PUB_QOS)
        # one active controller per command interface: the claim (docs/lifecycle.md), managed nodes only
        self.claim_topic = claim_name(command_name(self.mode))
        self.fqn = node.get_fully_qualified_name()
        self.claims: dict[str, tuple[int, float]] = {}   # other holders: (activation stamp, heard at)
        self.heard: set[str] = set()   # every other controller heard on the claim topic (claim or release)
        self.claim_stamp = 0           # our activation stamp (system clock, ns) while active
        self.claim_sent = 0.0          # when we last published our claim (monotonic)
        self.claim_pub: Any = None
        self.started = time.monotonic()
        # a handover at a state stamp (docs/lifecycle.md): the one active answers the states before
        # stop_at; the one taking over is active from its activation but answers from start_at
        self.stop_at = 0
        self.start_at = 0
        self.takeover_stamp = 0        # the claim stamp of the controller we take over from
        self.peer_command_ns = 0       # when the newest command on our command topic was sent (wall, ns)
        self.release_ns = 0            # when the last release was heard (wall, ns)
        if isinstance(node, ControllerNode):
            self.claim_pub = node.create_publisher(Header, self.claim_topic, CLAIM_QOS)
            self.claim_sub = node.create_subscription(Header, self.claim_topic, self.on_claim, CLAIM_SUB_QOS)
            self._publish_claim()   # stamp 0, latched: the others hear of us before any activation
        self.blend_ns = int(float(params['activation_blend']) * 1e9)
        self.autostart = bool(params['autostart'])
        self.lifecycle = 'unconfigured'   # unconfigured | inactive | active (the managed node's state)
        # (stamp, q - q_d, qd - qd_d) at the first answer after an activation on a running arm
        self.start: tuple[int, np.ndarray, np.ndarray] | None = None
        self.arm_start = False  # activated: the next answered state sets self.start
        # activated with a state pending: answer it at this time (monotonic)
        self.grace_until: float | None = None
        self.fresh_only = False  # activated on a running arm: states a peer answered are skipped (on_state)
        # our clock at the last activation (realtime: older states are skipped)
        self.activated_ns = 0
        self.catch_up_until = 0.0          # lockstep: wait for the peer commands until then (monotonic)
        self.peer_sub: Any = None              # our reader of the command topic (made in spin)
        self.answered: int | None = None       # the newest state stamp a command on the topic answered
        self.lockstep = bool(node.get_parameter('use_sim_time').value)
        rate = self.rate_hz
        self.period_ns = int(round(1e9 / rate))
        # raw: a message is size-checked before it is deserialised (messages.receive_*), so a
        # huge or malformed one costs little; the deep state queue keeps floods from pushing states out
        subs = [node.create_subscription(JointState, STATE_NAME, self.on_state, STATE_SUB_QOS, raw=True),
                node.create_subscription(JointTrajectory, SETPOINT_NAME, self.on_setpoint, SETPOINT_SUB_QOS,
                                         raw=True)]
        self.state_sub, self.setpoint_sub = subs
        self.spinner: Any = None
        self.ready = ReadyAnnouncer(node, subs, bool(params['announce_ready']))
        self.stamps: list[int] = []            # sorted setpoint stamps (ns)
        self.setpoints: dict[int, Setpoint] = {}
        self.pending: tuple[int, np.ndarray, np.ndarray] | None = None  # (stamp, q, qd) waiting
        self.quiet_since: float | None = None  # active: the last command, or the first state taken
        self.silence_told = 0.0                # when the last silence line was logged (monotonic)
        self.counts = {'states': 0, 'commands': 0, 'tracking_error_messages': 0, 'controller_states': 0,
                       'rejected_states': 0,
                       'rejected_setpoints': 0,
                       'setpoints': 0, 'stale': 0, 'replaced_pending': 0, 'implausible_setpoints': 0,
                       'implausible_states': 0, 'activations': 0, 'deactivations': 0,
                       'states_inactive': 0, 'late_after_activation': 0, 'activations_refused': 0,
                       'handovers_given': 0, 'handovers_taken': 0, 'handover_waits': 0,
                       'claims_lost': 0}
        self.compute_us = StreamingStats()      # bounded: a controller runs for days
        self.compute_window = StreamingStats()  # the same since the last /diagnostics
        period_us = 1e6 / rate
        self.window = Window()
        self.diagnostics = Diagnostics(node, self.health, [
            Threshold('compute_p99_us', 0.5 * period_us, period_us), Threshold('saturations', 0, 20),
            Threshold('rejected_states', 0, 100), Threshold('rejected_setpoints', 0, 100),
            Threshold('stale', 0, 20), Threshold('implausible_states', 0, 100)])
        # which are live: parameters.yaml (read_only: false); apply_parameters rebuilds the law
        self.live = LiveParameters(node, 'computed_torque_controller', self.apply_parameters)
        node.get_logger().info(f'law {self.law.name} on {len(self.joints)} joints {self.joints}')
        if isinstance(node, ControllerNode):
            node.adapter = self
            node.trigger_configure()
            if self.autostart:
                node.trigger_activate()
            else:
                node.get_logger().info('autostart false: inactive until activated (lifecycle ~/change_state)')
        else:  # a plain node (tests of the adapter): always active
            self.lifecycle = 'active'

    # -- lifecycle ---------------------------------------------------------------------
    def on_configure(self) -> bool:
        """Unconfigured -> inactive: the law from the current parameters, an empty setpoint store."""
        self.retired_saturations += self.law.saturations
        self.law = build_law(self.params, self.model)
        self.stamps, self.setpoints, self.pending = [], {}, None
        self.lifecycle = 'inactive'
        self.node.get_logger().info(f'configured: law {self.law.name}; inactive (no commands)')
        return True

    def on_activate(self) -> bool:
        """Inactive -> active: the next state answered starts from its measured position. Refused
        while another live controller holds the command interface's claim."""
        if self.claim_pub is not None and self.spinner is not None:
            # a lifecycle call (autostart activates before any discovery, as a lone controller)
            time.sleep(max(0.0, self.started + DISCOVERY_AGE - time.monotonic()))
        entered_ns = self.node.get_clock().now().nanoseconds
        if self.claim_pub is not None and self.start_at:
            # a handover: the holder stops at start_at (its handover.stop_at). Our claim, published
            # there, takes the holder's seniority, so each of the two keeps to its side of the stamp
            self._hear_every_claimant()
            holder = self._live_holder()
            self.takeover_stamp = self.claims[holder][0] if holder is not None else 0
            self.node.get_logger().info(
                f'activated for a handover at t={self.start_at / 1e9:.3f} s'
                f'{" from " + holder if holder else ""}: no commands before it')
            if self.newest_state is not None and self.start_at <= self.newest_state:
                # the stamp has passed (a lockstep plant runs fast): the other one stopped there, and
                # the states from it are ours; the newest (the one a lockstep plant waits on) first
                self._take_over()
        elif self.claim_pub is not None:
            self._hear_every_claimant()
            holder = self._live_holder()
            settle = time.monotonic() + CLAIM_SETTLE
            while holder is not None and time.monotonic() < settle:   # its release may be on its way
                time.sleep(0.01)
                holder = self._live_holder()
            # commands newer than every release, from a controller whose claim is not heard yet (its
            # writer has not matched ours): wait for the claim, and refuse if it never comes
            deadline = time.monotonic() + CLAIM_DISCOVERY
            while holder is None and self._unclaimed_commands() and time.monotonic() < deadline:
                time.sleep(0.01)
                holder = self._live_holder()
            interface = self.claim_topic[:-len('/claim')]
            if holder is not None or self._unclaimed_commands():
                self.counts['activations_refused'] += 1
                self.node.get_logger().error(
                    claim_refusal(holder, interface) if holder is not None else
                    f'activation refused: {interface} is being commanded by a controller whose claim is not '
                    'heard; deactivate it first')
                return False
            self.claim_stamp = time.time_ns()
            self._publish_claim()
        self.stop_at = 0
        if self.spinner is not None:
            # States queued while we were busy or descheduled are old: take them as inactive first (the
            # newest becomes the pending one), or each would be answered, late, after another
            # controller had answered it
            self.spinner.take_all(self.state_sub)
            self._drop_answered()
        # on a running arm the first answer starts from the measured state, and what the controller
        # before may have answered is skipped: a state seen, or any activation while spinning (a
        # lifecycle call: a reader that had matched no state before the activation can get the
        # backlog after it, and answer those states twice). Activated at start-up (autostart)
        # before any state, the controller answers as it always has (lockstep equals offline)
        running = self.newest_state is not None or self.spinner is not None
        self.last_state = None   # the first state after an activation is not judged by a jump
        self.lifecycle, self.arm_start, self.start = 'active', running, None
        self.fresh_only = running
        # realtime: the controller before answered no state stamped after its release (it deactivated
        # first), so states from then on are ours, also those that came while we waited to hear it
        # (taking our own "now" skipped 5 states, 25 ms, in every --switch-from: 3 held, 2 braked)
        self.activated_ns = min(self.node.get_clock().now().nanoseconds, max(entered_ns, self.release_ns))
        self.catch_up_until = time.monotonic() + ACTIVATION_CATCH_UP
        if (self.fresh_only and not self.lockstep and self.pending is not None
                and self._before_activation(self.pending[0])):
            # realtime: taken before we were active; the controller before may have answered it
            self.pending = None
            self.counts['late_after_activation'] += 1
        self.counts['activations'] += 1
        self.quiet_since = None
        self.node.get_logger().info(
            f'activated: law {self.law.name}; commands from the next state, '
            f'starting at the measured position (blend into the setpoints over {self.blend_ns / 1e9:g} s)')
        if self.start_at:
            self.pending = None   # before start_at: the other controller's
        if self.pending is not None:
            # The newest state seen may still wait for its answer (lockstep: the plant waits), or the
            # controller deactivated just before may have answered it: then the plant's next state is
            # on its way. Answer the pending one only if no newer state comes within ACTIVATION_GRACE and
            # no command for it is seen (answering at once sent a second command for an answered state
            # in about 1 of 3 switches).
            self.grace_until = time.monotonic() + ACTIVATION_GRACE
        return True

    def on_peer_command(self, raw: bytes, info: Any) -> None:
        """A command on our command topic (another controller's, or ours): the newest state answered,
        and when it was sent (the writer's clock)."""
        self.peer_command_ns = max(self.peer_command_ns, int(info['source_timestamp']))
        try:
            named = receive_command(raw, len(self.joints))[0]
        except InputError:
            return
        if named is not None and (self.answered is None or named > self.answered):
            self.answered = named

    def _drop_answered(self) -> None:
        """Forget the pending state if a command for it (or a newer one) is on the command topic."""
        if self.peer_sub is not None and self.spinner is not None:
            self.spinner.take_all(self.peer_sub)
        if self.pending is not None and self.answered is not None and self.pending[0] <= self.answered:
            self.pending = None

    def on_deactivate(self) -> bool:
        self.lifecycle = 'inactive'
        self.stop_at = self.start_at = 0
        self._release_claim()
        self.counts['deactivations'] += 1
        self.node.get_logger().info(
            f'deactivated after {self.counts["commands"]} commands: no commands now (the plant applies its '
            'safe action)')
        return True

    def on_cleanup(self) -> bool:
        self.lifecycle = 'unconfigured'
        self.stamps, self.setpoints, self.pending = [], {}, None
        self.node.get_logger().info('cleaned up: unconfigured (states and setpoints ignored)')
        return True

    def on_shutdown(self) -> bool:
        self.lifecycle = 'finalized'
        self._release_claim()
        return True

    # -- the claim: one active controller per command interface --------------------------
    def _publish_claim(self) -> None:
        msg = Header(frame_id=self.fqn)
        msg.stamp = ns_stamp(self.claim_stamp)
        self.claim_pub.publish(msg)
        self.claim_sent = time.monotonic()

    def _release_claim(self) -> None:
        if self.claim_pub is not None and self.claim_stamp:
            self.claim_stamp = 0
            self.release_ns = time.time_ns()   # our own commands before now are explained
            # at exit after SIGINT the signal handler's thread shuts the context down, also between
            # a check and the publish: then the claim's lease ends it
            try:
                self._publish_claim()   # stamp 0: released
            except RCLError:
                if self.node.context.ok():
                    raise

    def on_claim(self, msg: Header, info: Any) -> None:
        """Another controller's claim (or release). Two activations at once both found no claim:
        the earlier activation stamp (then the smaller name) keeps it, the other deactivates."""
        name, stamp = msg.frame_id, stamp_ns(msg.stamp)
        if not name or name == self.fqn:
            return
        self.heard.add(name)
        if not stamp:
            self.claims.pop(name, None)
            # its commands sent before it released are explained
            self.release_ns = max(self.release_ns, int(info['source_timestamp']))
            return
        self.claims[name] = (stamp, time.monotonic())
        if self.lifecycle == 'active' and self.claim_stamp and (stamp, name) < (self.claim_stamp, self.fqn):
            if self.stop_at:   # the controller we hand over to: it has reached the stamp first
                self._hand_over(f'to {name}')
                return
            self.counts['claims_lost'] += 1
            self.node.get_logger().error(
                f'claim lost: {name} activated first on {self.claim_topic[:-len("/claim")]}; deactivating')
            self.node.trigger_deactivate()

    def _take_claims(self) -> None:
        while (taken := self.claim_sub.handle.take_message(Header, False)) is not None:
            self.on_claim(*taken)

    def _unclaimed_commands(self) -> bool:
        """A command sent within the lease and after every release heard: some controller is active."""
        if self.peer_sub is None:
            return False
        while (taken := self.peer_sub.handle.take_message(Float64MultiArray, True)) is not None:
            self.on_peer_command(*taken)
        return self.peer_command_ns > max(self.release_ns, time.time_ns() - int(CLAIM_LEASE * 1e9))

    def _claim_publishers(self) -> set[str]:
        return {(i.node_namespace.rstrip('/') + '/' + i.node_name)
                for i in self.node.get_publishers_info_by_topic(self.claim_pub.topic_name)} - {self.fqn}

    def _hear_every_claimant(self) -> None:
        """Wait (up to CLAIM_DISCOVERY) until every other claim publisher in the graph has been
        heard: its latched claim or release arrives once its writer has matched our reader."""
        deadline = time.monotonic() + CLAIM_DISCOVERY
        self._take_claims()
        while not self._claim_publishers() <= self.heard and time.monotonic() < deadline:
            time.sleep(0.01)
            self._take_claims()

    def _live_holder(self) -> str | None:
        """The other controller whose claim is live (heard within CLAIM_LEASE, and its node still
        has a claim publisher: a killed process's claim expires in the lease), earliest first."""
        self._take_claims()
        now = time.monotonic()
        live = [(stamp, name) for name, (stamp, heard) in self.claims.items() if now - heard <= CLAIM_LEASE]
        if not live:
            return None
        pubs = self._claim_publishers()
        live = sorted(c for c in live if c[1] in pubs)
        return live[0][1] if live else None

    def _keep_claim(self) -> bool:
        """While active: re-publish the claim every CLAIM_HEARTBEAT. If we were not running for longer
        than the lease (stopped, starved), another controller may have taken the interface meanwhile:
        the claim is renewed with a new stamp, so that the tie-break hands it to the other one.
        False if we lost it."""
        if self.claim_pub is None or not self.claim_stamp:
            return True
        gap = time.monotonic() - self.claim_sent
        if gap >= CLAIM_HEARTBEAT:
            if gap > CLAIM_LEASE:
                self.claim_stamp = time.time_ns()
            self._publish_claim()
            self._take_claims()
        return self.lifecycle == 'active'

    def health(self) -> dict[str, Any]:
        """/diagnostics figures: counts over the last period (wall), compute time so far."""
        w, c = self.window, self.counts
        w.tick()
        out: dict[str, Any] = {'law': self.law.name, 'lifecycle': self.lifecycle,
                               'command_rate_hz': w.rate('commands', c['commands'])}
        if self.compute_window.count:
            out['compute_p99_us'] = self.compute_window.percentile(99)
            self.compute_window.reset()
        out['saturations'] = w.delta('saturations', self.retired_saturations + self.law.saturations)
        for key in ('rejected_states', 'rejected_setpoints', 'stale', 'implausible_states'):
            out[key] = w.delta(key, c[key])
        out['commands_total'] = c['commands']
        return out

    # -- live parameters ---------------------------------------------------------------
    def note_unstable(self, note: str) -> None:
        """Log the warning of gains accepted past the sampled limit (allow_unstable_gains)."""
        if note:
            self.node.get_logger().warning(note)

    def apply_parameters(self, changes: dict[str, Any]) -> str:
        """Rebuild the law from the parameters with `changes` merged in, by the start-up rules,
        and swap it in; ConfigError/ModelError/ValueError (and nothing changed) if invalid.

        No lock: this runs in the node's only thread, between two states (the parameter
        services are served by the same single-threaded executor as on_state), so the next
        state is answered by the new law and no state by a mix of the two.
        """
        hand = {n: int(v) for n, v in changes.items() if n.startswith('handover.')}
        if hand:
            if len(hand) != len(changes):
                raise ConfigError(f'{next(iter(hand))}: set it alone, not with other parameters')
            return self._set_handover(hand)
        params = with_changes(self.params, changes)
        if set(changes) == {'controller.adaptation.freeze'}:   # the running estimate is kept
            if hasattr(self.law, 'frozen'):
                self.law.frozen = bool(changes['controller.adaptation.freeze'])
            self.params = params
            return f"adaptation {'frozen' if changes['controller.adaptation.freeze'] else 'running'}"
        ctl = params.get('controller', {})
        unused = [n for n in changes if n.endswith(('.natural_frequency', '.damping_ratio'))
                  and not n.startswith('controller.task_')]
        if unused and ('kp' in ctl or 'kv' in ctl):
            raise ConfigError(f'{unused[0]}: not in use (controller.kp and controller.kv set the gains)')
        model = self.model
        if any(n.startswith('controller.model_error.') for n in changes):
            model = estimate_model(params, self.true_model)
        law = build_law(params, model)
        check_law_mode(law.name, self.mode)   # the command topic is fixed at start-up
        self.note_unstable(check_sampled_stability(params, law, self.rate_hz))  # refuses past the limit
        self.retired_saturations += self.law.saturations
        self.params, self.model, self.law = params, model, law
        return f'law {law.name}, Kp {law.gains.kp.tolist()}, Kv {law.gains.kv.tolist()}'

    def _hand_over(self, how: str) -> None:
        """The handover stamp is reached: released, then deactivated at once (the states after
        this one find us inactive)."""
        self.counts['handovers_given'] += 1
        self._release_claim()
        self.node.get_logger().info(f'handed over {how}: deactivating')
        self.node.trigger_deactivate()

    def _take_over(self) -> None:
        """The handover stamp is reached: our claim, with the seniority of the one we take over from."""
        self.start_at = 0
        self.counts['handovers_taken'] += 1
        holder = self._live_holder()   # heard by now, if not at the activation
        senior = self.claims[holder][0] if holder is not None else self.takeover_stamp
        self.claim_stamp = senior - 1 if senior else time.time_ns()
        self._publish_claim()

    def _set_handover(self, hand: dict[str, int]) -> str:
        """handover.stop_at / start_at: checked against the lifecycle and the newest state."""
        for name, at in hand.items():
            # (a start stamp already past is taken: the states from it are ours at the activation)
            past = self.newest_state is not None and at <= self.newest_state
            if name == 'handover.stop_at' and at and past:
                raise ConfigError(f'{name}: t={at / 1e9:.3f} s is not after the newest state '
                                  f't={self.newest_state / 1e9:.3f} s')
            giving = name == 'handover.stop_at'
            if at and (self.lifecycle == 'active') != giving:
                who = 'only an active one hands over' if giving else 'only an inactive one takes over'
                raise ConfigError(f'{name}: the controller is {self.lifecycle}; {who}')
        self.stop_at = hand.get('handover.stop_at', self.stop_at)
        self.start_at = hand.get('handover.start_at', self.start_at)
        self.params = with_changes(self.params, hand)
        return ', '.join(f'{n} t={v / 1e9:.3f} s' for n, v in hand.items())

    # -- setpoints ---------------------------------------------------------------------
    def on_setpoint(self, raw: bytes) -> None:
        """A setpoint message: every point stored by its stamp, or the whole message refused."""
        if self.lifecycle not in ('active', 'inactive'):
            return
        try:
            points = receive_setpoints(raw, self.joints)
        except InputError as exc:
            self.counts['rejected_setpoints'] += 1
            self.warn.warning('setpoint', f'setpoint rejected: {exc}')
            return
        for ns, sp in points:
            if ns not in self.setpoints and (len(self.stamps) >= self.max_setpoints or (
                    self.newest_state is not None and ns > self.newest_state + self.max_ahead_ns)):
                # implausible (far future) or more than the store holds: a hostile or broken publisher
                self.counts['implausible_setpoints'] += 1
                self.warn.warning(
                    'setpoint store', f'setpoint for t={ns / 1e9:.3f} s dropped: '
                    + ('the store is full' if len(self.stamps) >= self.max_setpoints else
                       f'more than max_setpoint_ahead ({self.max_ahead_ns / 1e9:g} s) after the newest '
                       'state'))
                continue
            self.counts['setpoints'] += 1
            if ns not in self.setpoints:
                bisect.insort(self.stamps, ns)
            self.setpoints[ns] = sp
        if (self.pending is not None and points[-1][0] >= self.pending[0] and self.lifecycle == 'active'
                and self.grace_until is None):  # (in the activation grace the spin loop decides)
            self.handle(*self.pending, first=False)

    def setpoint_for(self, ns: int) -> Setpoint | None:
        """The setpoint for stamp ns: exact, or interpolated between its two neighbours when the
        one before is at most setpoint_timeout old. Across a wider hole the stream is stale: a
        lone (fake) setpoint seconds ahead would otherwise be chased once the stream stops."""
        sp = self.setpoints.get(ns)
        if sp is not None:
            return sp
        i = bisect.bisect_left(self.stamps, ns)
        if i == 0 or i == len(self.stamps):
            return None
        a, b = self.stamps[i - 1], self.stamps[i]
        if ns - a > self.setpoint_timeout_ns:
            return None
        w = (ns - a) / (b - a)
        sa, sb = self.setpoints[a], self.setpoints[b]
        mix = lambda x, y: (1 - w) * x + w * y  # noqa: E731
        eff = None if sa.effort is None or sb.effort is None else mix(sa.effort, sb.effort)
        return Setpoint(ns / 1e9, mix(sa.q, sb.q), mix(sa.qd, sb.qd), mix(sa.qdd, sb.qdd), eff)

    def _prune(self, ns: int) -> None:
        keep_from = bisect.bisect_left(self.stamps, ns - 1_000_000_000)
        for old in self.stamps[:keep_from]:
            del self.setpoints[old]
        del self.stamps[:keep_from]

    # -- states ------------------------------------------------------------------------
    def on_state(self, raw: bytes) -> None:
        if self.lifecycle not in ('active', 'inactive'):
            return
        try:
            ns, q, qd = receive_state(raw, self.joints)
        except InputError as exc:
            self.counts['rejected_states'] += 1
            self.warn.warning('state', f'JointState rejected, no command sent: {exc}')
            return
        if self.newest_state is not None and ns > self.newest_state + self.max_ahead_ns:
            self.counts['implausible_states'] += 1
            self.warn.warning(
                'state stamp',
                f'JointState rejected, no command sent: stamped t={ns / 1e9:.3f} s, more than '
                'max_setpoint_ahead '
                f'after the newest state (t={self.newest_state / 1e9:.3f} s)')
            return
        if not self._plausible(ns, q):
            return
        if self.quiet_since is None and self.lifecycle == 'active':
            self.quiet_since = time.monotonic()
        if self.spinner is not None:
            # every setpoint that has arrived counts for this state (after a stall or a feed hold
            # the replacements are queued behind the states); taken after the checks, so a rejected
            # state costs no take, and before newest_state moves, which judges them
            self.spinner.take_all(self.setpoint_sub)
        self.newest_state = ns if self.newest_state is None else max(self.newest_state, ns)
        self._drop_implausible()
        if self.lifecycle != 'active':
            self.counts['states_inactive'] += 1
            self.pending = (ns, q, qd)  # the newest: what an activation answers first
            self._prune(ns)
            return
        if self.stop_at and ns >= self.stop_at:
            self._hand_over(f'at t={ns / 1e9:.3f} s')   # the first state of the next controller
            return
        if self.start_at:
            if ns < self.start_at:
                self.counts['handover_waits'] += 1   # the other controller's
                self._prune(ns)
                return
            self._take_over()
            self.fresh_only = False   # the other answered exactly the states before: this one is ours
            self.pending = None
        if self.fresh_only:
            # Just activated on a running arm: states queued behind a starved DDS thread arrive
            # now, and the controller active before may have answered them (they would be
            # answered twice). A state that a command on the topic
            # answers (or a newer one) is skipped; but our reader of those commands lags too, so:
            # realtime: a state stamped before our activation is skipped (the controller before
            # was deactivated first; one publisher, in order: every later state is newer), and
            # only the newest of what is queued is answered (by the spin loop, once the queue is
            # taken); lockstep: a state is answered once it has been the newest for
            # ACTIVATION_GRACE and the commands have caught up (the spin loop).
            self._drop_answered()
            if (self.answered is not None and ns <= self.answered) or (
                    not self.lockstep and self._before_activation(ns)):
                self.counts['late_after_activation'] += 1
                return
            if self.pending is not None:
                self.counts['late_after_activation'] += 1
            self.pending = (ns, q, qd)
            if self.lockstep:
                self.grace_until = time.monotonic() + ACTIVATION_GRACE
            return
        self.grace_until = None  # a newer state than the one pending at activation: answer it
        if not self._keep_claim():
            return
        self.handle(ns, q, qd, first=True)

    def _plausible(self, ns: int, q: np.ndarray) -> bool:
        """A state not taken before (its stamp) whose position is reachable from the last accepted
        one (velocity bounds times the periods between them); else refused and counted. The first
        state after an activation (or a second of silence) is not judged."""
        if ns in self.seen:
            why = 'a state with this stamp was answered already'
        elif self.last_state is not None and abs(ns - self.last_state[0]) <= 1_000_000_000:
            periods = max(1.0, np.ceil(abs(ns - self.last_state[0]) / self.period_ns))
            jump = np.abs(q - self.last_state[1])
            if not np.any(jump > periods * self.jump_bound):
                why = ''
            else:
                j = int(np.argmax(jump / self.jump_bound))
                why = (f'{self.joints[j]} moved {jump[j]:.3g} rad in {periods:g} period(s) '
                       f'(bound {self.jump_bound[j]:.3g} rad per period)')
        else:
            why = ''
        if why:
            self.counts['implausible_states'] += 1
            self.warn.warning('state jump',
                              f'JointState at t={ns / 1e9:.3f} s refused, no command sent: {why}')
            return False
        self.last_state = (ns, q)
        return True

    def _answered(self, ns: int) -> None:
        """Remember a stamp we sent a command for: a second state with it is not answered."""
        self.seen.add(ns)
        self.seen_order.append(ns)
        if len(self.seen_order) > SEEN_STAMPS:
            self.seen.discard(self.seen_order.popleft())

    def _before_activation(self, ns: int) -> bool:
        """Realtime: a state stamped before our activation (on our clock, if it is the plant's time base)."""
        return 0 < self.activated_ns - ns <= ACTIVATION_CLOCK_BOUND_NS

    def _drop_implausible(self) -> None:
        """Forget setpoints stamped beyond newest state + max_setpoint_ahead (e.g. taken before the
        first state): staleness is then judged against the newest plausible setpoint."""
        assert self.newest_state is not None
        cut = bisect.bisect_right(self.stamps, self.newest_state + self.max_ahead_ns)
        if cut < len(self.stamps):
            self.counts['implausible_setpoints'] += len(self.stamps) - cut
            for old in self.stamps[cut:]:
                del self.setpoints[old]
            del self.stamps[cut:]

    def handle(self, ns: int, q: np.ndarray, qd: np.ndarray, first: bool) -> None:
        """Command for the state at stamp ns, or keep it pending (counted once, on first sight)."""
        sp = self.setpoint_for(ns)
        if sp is None or not self.outputs_matched():
            if first:
                if self.pending is not None:
                    self.counts['replaced_pending'] += 1
                before = bisect.bisect_right(self.stamps, ns)   # the newest setpoint at or before ns
                if sp is None and before and ns > self.stamps[before - 1] + self.setpoint_timeout_ns:
                    self.counts['stale'] += 1
                    self.warn.warning(
                        'stale', f'no setpoint for t={ns / 1e9:.3f} s (newest before it '
                        f'{self.stamps[before - 1] / 1e9:.3f} s): setpoints are stale, no command sent')
            self.pending = (ns, q, qd)  # a newer state replaces it; lockstep start-up waits here
            return
        self.pending = None
        self.counts['states'] += 1
        t0 = time.perf_counter()
        sp = self.reference(ns, q, qd, sp)
        tau = self.law.update(sp.t, q, qd, sp)
        dt_us = (time.perf_counter() - t0) * 1e6
        self.compute_us.add(dt_us)
        self.compute_window.add(dt_us)
        publish_counted(self.cmd_pub, command_msg(ns, tau), self.counts, 'commands')
        self.quiet_since = time.monotonic()
        self._answered(ns)
        publish_counted(self.err_pub, joint_state_msg(ns, self.joints, sp.q - q, sp.qd - qd, tau),
                        self.counts, 'tracking_error_messages')
        estimate = getattr(self.law, 'estimate', None)
        if estimate is not None:
            self.estimate_pub.publish(command_msg(ns, estimate()))
        if self.state_pub.get_subscription_count():   # 1 us to ask; 32 us to build and publish
            self.state_pub.publish(controller_state_msg(ns, self.joints, sp, q, qd, tau))
            self.counts['controller_states'] += 1
        self._prune(ns)

    def reference(self, ns: int, q: np.ndarray, qd: np.ndarray, sp: Setpoint) -> Setpoint:
        """The setpoint; after an activation, the setpoint plus offsets that make the first answered
        state's reference its measured position and velocity, fading out over activation_blend
        (quintic Hermite: reference velocity and acceleration continuous). Exactly the setpoint
        when both offsets are 0."""
        if self.arm_start:
            self.arm_start = False
            dq, dv = q - sp.q, qd - sp.qd
            self.start = (ns, dq, dv) if np.any(dq != 0.0) or np.any(dv != 0.0) else None
            if self.start is not None:
                self.node.get_logger().info(
                    f'start at t={ns / 1e9:.3f} s from the measured state: offset to the setpoint '
                    f'{np.round(dq, 6).tolist()} rad, {np.round(dv, 6).tolist()} rad/s, fading over '
                    f'{self.blend_ns / 1e9:g} s')
        if self.start is None:
            return sp
        t0, dq, dv = self.start
        T = self.blend_ns / 1e9
        h0, h1 = blend((ns - t0) / self.blend_ns)
        if h0 == (0.0, 0.0, 0.0):
            self.start = None
            return sp
        # effort None: a feed-forward law takes the model torque at this reference, not the stream's
        return Setpoint(sp.t, sp.q + h0[0] * dq + h1[0] * T * dv, sp.qd + h0[1] / T * dq + h1[1] * dv,
                        sp.qdd + h0[2] / T ** 2 * dq + h1[2] / T * dv, None)

    def outputs_matched(self) -> bool:
        own = 1 if self.peer_sub is not None else 0  # our own reader of the command topic is no consumer
        return (self.cmd_pub.get_subscription_count() - own >= self.wait_for
                and self.err_pub.get_subscription_count() >= self.wait_for_err)

    def spin(self, executor: SingleThreadedExecutor) -> int:
        if hasattr(executor, 'take_all'):
            self.spinner = executor
            # made after the Spinner, so not in its wait set (no wake-up per command): taken at activation
            # only (and by the executor's housekeeping, one at a time), it says which states were answered
            self.peer_sub = self.node.create_subscription(Float64MultiArray, command_name(self.mode),
                                                          self.on_peer_command,
                                                          COMMAND_SUB_QOS, raw=True)
        # every queued state at each wake-up (each answered in order): under a flood, a wake-up per message
        # costs most
        spin = getattr(executor, 'spin_all', executor.spin_once)
        # The command topic may match after the first state: retry a pending state then.
        while True:
            self.ready.poll()
            self._keep_claim()
            wait = 0.05 if self.grace_until is None else min(0.05,
                                                             max(self.grace_until - time.monotonic(), 0.0))
            spin(timeout_sec=wait)
            if self.grace_until is not None:
                if time.monotonic() < self.grace_until:
                    continue
                self.grace_until = None
                if self.pending is not None and self.lifecycle == 'active':
                    # no newer state within the grace: the plant still waits for this one (lockstep),
                    # unless a command for it came meanwhile (from the controller deactivated just
                    # before), or it is a period old on our clock (realtime: the plant has moved on;
                    # in lockstep our /clock is served every 0.1 s only, so it decides nothing there)
                    self._drop_answered()
                    if self.pending is None:
                        continue
                    if (self.lockstep and self.fresh_only and time.monotonic() < self.catch_up_until
                            and (self.answered is None or self.answered < self.pending[0] - self.period_ns)):
                        # the command for the state before is not seen yet: our reader lags the
                        # states, and the one pending may be answered already
                        self.grace_until = time.monotonic() + ACTIVATION_GRACE / 5
                        continue
                    age = self.node.get_clock().now().nanoseconds - self.pending[0]
                    # (else: other time bases)
                    if not self.lockstep and self.period_ns <= age < 10_000_000_000:
                        self.pending = None   # too old to answer: the next state is answered
                        continue
            if self.pending is not None and self.lifecycle == 'active' and self.outputs_matched():
                self.fresh_only = False   # the newest of the backlog answered: from here on, state by state
                self.handle(*self.pending, first=False)
            self._report_silence()

    def _report_silence(self) -> None:
        """Active, states taken, and no command for SILENCE_S while a state waits or the states'
        publisher is still in the graph: say what the controller waits for."""
        if self.lifecycle != 'active' or self.quiet_since is None:
            return
        now = time.monotonic()
        quiet = now - self.quiet_since
        if quiet < SILENCE_S or now - self.silence_told < SILENCE_REPEAT_S:
            return
        if self.pending is None and not self.node.count_publishers(self.state_sub.topic_name):
            return   # the states stopped with their publisher (a replay that ended, a plant stopped)
        self.silence_told = now
        own = 1 if self.peer_sub is not None else 0
        stamp = lambda ns: 'none' if ns is None else f't={ns / 1e9:.3f} s'  # noqa: E731
        span = f' ({stamp(self.stamps[0])} to {stamp(self.stamps[-1])})' if self.stamps else ''
        self.node.get_logger().warning(
            f'active, no command for {quiet:.1f} s: pending state '
            f'{stamp(None if self.pending is None else self.pending[0])}, newest {stamp(self.newest_state)}; '
            f'{len(self.stamps)} setpoints{span}; command readers '
            f'{self.cmd_pub.get_subscription_count() - own}/{self.wait_for}, tracking error readers '
            f'{self.err_pub.get_subscription_count()}/{self.wait_for_err}; '
            f'{self.counts["late_after_activation"]} states skipped after the activation')

    def close(self) -> None:
        self._release_claim()
        stats: dict[str, Any] = dict(self.counts)
        stats['saturations'] = self.retired_saturations + self.law.saturations
        stats['compute_us'] = percentiles(self.compute_us)
        stats['controller_state_messages'] = stats.pop('controller_states')
        stats['lifecycle'] = self.lifecycle
        write_stats(self.stats_file, stats)


def main(args: list[str] | None = None) -> int:
    return run('computed_torque_controller', ComputedTorqueController, args, node_class=ControllerNode)


if __name__ == '__main__':
    raise SystemExit(main())

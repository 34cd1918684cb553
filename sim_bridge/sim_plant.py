"""sim_plant: the true manipulator, integrated by the core's RK4 plant, over ROS 2.

Publishes sensor_msgs/JointState on /joint_states (with the effort applied over the step that
led to the state) and takes std_msgs/Float64MultiArray on /effort_controller/commands in model
joint order, as ros2_control's effort forwarding controller does; in servo mode it takes
position references on /position_controller/commands and runs the servo loop and motors
inside (docs/servo.md). A command names the state it answers (`state_stamp_ns=<stamp>`);
unpaired and bad commands are counted and ignored, the last valid command stands.

Timing (docs/timing.md): lockstep publishes /clock and integrates step k only once the command
for state k has arrived; realtime runs a wall timer after a start handshake, applies late
commands up to `max_late_periods`, and counts late ticks as missed. Without an on-time command
it applies its safe action and reports a feed hold (docs/safety.md). It starts once its subscribers
and the other nodes' ~/ready are there. Safety and timing parameters are live (docs/architecture.md).
"""
from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String

from robot_control.core.pairing import LATE, PAIRED, CommandPairing
from robot_control.core.plant import EncoderNoise, Plant
from robot_control.core.simulate import period_ns
from robot_control.core.stats import StreamingStats
from robot_control.core.validation import ConfigError
from robot_control.params.config import (
    build_model,
    build_servo,
    build_trajectory,
    encoder_noise,
    float_list,
    plant_mode,
    robot_description_text,
)
from robot_control.params.schema import SCHEMA
from robot_control.ros.diagnostics import Diagnostics, Threshold, Window
from robot_control.ros.live_params import LiveParameters
from robot_control.ros.logs import Throttle, capped
from robot_control.ros.messages import (
    InputError,
    feed_hold_msg,
    joint_state_msg,
    ns_stamp,
    receive_command,
    warm_up,
)
from robot_control.ros.names import (
    CLOCK_QOS,
    COMMAND_SUB_QOS,
    FEED_HOLD_QOS,
    FEED_HOLD_TOPIC,
    READY_QOS,
    ROBOT_DESCRIPTION_NAME,
    ROBOT_DESCRIPTION_QOS,
    STATE_NAME,
    STATE_PUB_QOS,
    command_name,
)
from robot_control.ros.node_params import declare_parameters, node_params, str_list
from robot_control.ros.spin import percentiles, publish_counted, run, write_stats

#: Lockstep, past command_timeout: one more wait for what the DDS threads have yet to deliver.
LAST_WAIT_S = 0.02


def pairing_window(max_late: int) -> int:
    """How many published states the pairing remembers: room for max_late_periods with margin."""
    return max(200, 4 * (max_late + 1))


class SimPlant:
    def __init__(self, node: Node) -> None:
        self.node = node
        declare_parameters(node, 'sim_plant')
        params = node_params(node, 'sim_plant')
        # throttled in the plant's own sim time: it is the clock of the stack (ros/logs.py)
        self.warn = Throttle(node.get_logger(), lambda: self.t_ns, float(params['warning_period']))
        # every parameter read below is declared (parameters.yaml gives its default) and its type and range
        # were checked by node_params: only what the schema cannot say is checked here
        cfg = params['plant']
        model = build_model(params)
        if not cfg['friction'] and model.description is not None:
            from dataclasses import replace
            desc = model.description
            model = type(model).from_description(replace(desc, joints=tuple(
                replace(j, friction_viscous=0.0, friction_coulomb=0.0) for j in desc.joints)))
        self.model = model
        self.joints = list(model.joint_names)
        warm_up(self.joints)  # before the first command: the receive path's one-off start-up cost
        self.timing = str(cfg['timing'])
        rate = float(cfg['rate_hz'])
        self.period = period_ns(rate)
        # the live ones: each is an attribute named as its parameter in plant.* (apply_parameters)
        self.safe_action = str(cfg['safe_action'])
        self.damping = float(cfg['damping'])
        self.command_timeout = float(cfg['command_timeout'])
        self.max_late_periods = int(cfg['max_late_periods'])
        duration = float(cfg['duration'])
        self.pairing_on = bool(cfg['command_pairing'])
        self.start_timeout = float(cfg['start_timeout'])
        self.last_step = int(round(duration * 1e9 / self.period)) if duration > 0 else None
        self.wait_for = int(params['wait_for_subscribers'])
        self.wait_for_clock = int(params['wait_for_clock_subscribers'])
        ready_topics = str_list(params['wait_for_ready'], 'wait_for_ready')
        self.stats_file = str(params['stats_file'])
        if 'initial_positions' in cfg:
            q0 = float_list(params, 'plant.initial_positions', model.dof)
            qd0 = None
        else:
            start = build_trajectory(params, model, params['case'] or None).sample(0.0)
            q0, qd0 = start.q, start.qd
        limits = float_list(params, 'plant.effort_limits')
        if limits.tolist() == [0.0]:
            limits = model.effort_limits
        elif limits.shape != (model.dof,) or not np.all(limits > 0):
            raise ConfigError(f'plant.effort_limits: expected {model.dof} positive values, got '
                              f'{limits.tolist()}')
        self.mode = plant_mode(params)
        self.what = 'position' if self.mode == 'servo' else 'effort'   # for the log lines
        try:
            self.plant = Plant(model, q0, qd0, substeps=int(cfg['substeps']),
                               effort_limits=limits, servo=build_servo(params, model.dof))
        except ValueError as exc:
            raise ConfigError(f'plant: {exc}') from None
        # what the encoders report: state k's noise is drawn from (seed, k), as offline
        self.measure = (encoder_noise(params) or EncoderNoise()).measure
        self.state_pub = node.create_publisher(JointState, STATE_NAME, STATE_PUB_QOS)
        self.clock_pub = node.create_publisher(Clock, '/clock',
                                               CLOCK_QOS) if self.timing == 'lockstep' else None
        self.hold_pub = node.create_publisher(DiagnosticArray, FEED_HOLD_TOPIC, FEED_HOLD_QOS)
        # the arm's URDF, latched, as robot_state_publisher offers it: the recorder writes it and
        # the per-link transforms (/tf) into the bag, so that a viewer shows the arm moving
        self.description_pub = node.create_publisher(String, ROBOT_DESCRIPTION_NAME, ROBOT_DESCRIPTION_QOS)
        self.description_pub.publish(String(data=robot_description_text(params, model)))
        # raw, size-checked before it is deserialised; deep, so a flood does not push the answer out
        node.create_subscription(Float64MultiArray, command_name(self.mode), self.on_command, COMMAND_SUB_QOS,
                                 raw=True)
        self.not_ready = set(ready_topics)
        for topic in ready_topics:
            try:
                node.create_subscription(String, topic, lambda msg, t=topic: self.on_ready(t, msg), READY_QOS)
            except Exception as exc:  # an invalid topic name
                raise ConfigError(f'wait_for_ready: {exc}') from None
        self.pairing = CommandPairing(window=pairing_window(self.max_late_periods))
        self.counts = {'states': 0, 'commands': 0, 'rejected_commands': 0, 'unpaired_commands': 0,
                       'on_time_commands': 0, 'late_commands': 0, 'late_steps': 0, 'safe_steps': 0,
                       'timeouts': 0, 'missed_ticks': 0,
                       'saturated_steps': 0, 'feed_holds': 0, 'feed_hold_messages': 0, 'clock': 0}
        self.step_wall = StreamingStats()       # bounded summaries, not lists: a plant runs for days
        self.sent_wall: dict[int, float] = {}   # state stamp -> monotonic time it was published
        self.latency_us = StreamingStats()      # state published -> its command received (plant's clock)
        # the same since the last /diagnostics (its p99 is of now, not of the run)
        self.latency_window = StreamingStats()
        self.tick_late_us = StreamingStats()    # realtime: how late each tick woke
        self.late_at: list[int] = []            # realtime: the first 1000 states whose command came late
        # realtime: the first 1000 steps not driven by their own answer
        self.off_beat_at: list[int] = []
        self.k = 0
        self.t_ns = 0
        self.start_ns = 0
        self.in_safe = False
        self.hold_since: int | None = None
        self.rejected_for: int | None = None  # the state whose answer was invalid (lockstep: safe step now)
        self.completed = False
        self.live = LiveParameters(node, 'sim_plant', self.apply_parameters)   # which: parameters.yaml
        period_us = self.period / 1e3
        self.window = Window()
        self.diagnostics = Diagnostics(node, self.health, [
            Threshold('on_time_fraction', 0.999, 0.95, below=True), Threshold('safe_steps', 0, 20),
            Threshold('saturated_steps', 0, 20), Threshold('missed_ticks', 0, 20),
            Threshold('rejected_commands', 0, 100), Threshold('unpaired_commands', 0, 100),
            Threshold('command_latency_p99_us', 0.6 * period_us, period_us)])
        node.get_logger().info(f'{self.timing} {self.mode} plant, {len(self.joints)} joints, {rate:g} Hz, '
                               f'safe action {self.safe_action}')

    def health(self) -> dict[str, Any]:
        """/diagnostics figures: counts over the last period (wall), and the state now."""
        w, c = self.window, self.counts
        w.tick()
        states = w.delta('states', c['states'])
        on_time = w.delta('on_time', c['on_time_commands'])
        out: dict[str, Any] = {'timing': self.timing, 'stepping': self.k > 0 and not self.completed,
                               'in_safe_action': self.in_safe,
                               'state_rate_hz': states / w.seconds if w.seconds else 0.0}
        if self.timing == 'realtime' and states:
            out['on_time_fraction'] = on_time / states
        for key in ('safe_steps', 'saturated_steps', 'missed_ticks', 'rejected_commands',
                    'unpaired_commands'):
            out[key] = w.delta(key, c[key])
        if self.latency_window.count:
            out['command_latency_p99_us'] = self.latency_window.percentile(99)
            self.latency_window.reset()
        out['states_total'], out['safe_steps_total'] = c['states'], c['safe_steps']
        return out

    def apply_parameters(self, changes: Mapping[str, Any]) -> str:
        """Set every change (LiveParameters has checked each by the schema, the start-up rules of
        these four): plant.<name> is attribute <name>, read afresh at every step.

        No lock: this runs in the node's only thread, between two steps (the parameter
        services are served by the executor the stepping loop spins), and every step reads
        these attributes afresh, so the next step uses the new values. A lockstep wait that
        has begun keeps the timeout it began with.
        """
        for name, value in changes.items():
            value = float(value) if SCHEMA[name].type == 'double' else value
            setattr(self, name.removeprefix('plant.'), value)
        if 'plant.max_late_periods' in changes:
            self.pairing.window = pairing_window(self.max_late_periods)
        return ''

    def on_command(self, raw: bytes) -> None:
        try:
            named, data = receive_command(raw, len(self.joints))  # the stamp it names, its efforts
        except InputError as exc:  # too large to be a command of these joints, or not deserialisable
            self.counts['rejected_commands'] += 1
            self.warn.warning('command',
                              f'{self.what} command rejected ({exc}); the last valid command stands')
            return
        if data.shape != (len(self.joints),) or not np.all(np.isfinite(data)):
            self.counts['rejected_commands'] += 1
            why = (f'{data.shape[0]} values for {len(self.joints)} joints'
                   if data.shape != (len(self.joints),) else 'NaN or inf values')
            self.warn.warning('command',
                              f'{self.what} command rejected ({why}); the last valid command stands')
            self.rejected_for = named if self.pairing_on else self.t_ns
            return
        stamp = named if self.pairing_on else self.t_ns
        verdict = self.pairing.receive(stamp, data)
        if verdict == PAIRED or verdict == LATE:
            self.counts['commands'] += 1
            sent = self.sent_wall.get(stamp) if stamp is not None else None
            if sent is not None and stamp != self.start_ns:  # state 0's wait is the start handshake
                latency = (time.monotonic() - sent) * 1e6
                self.latency_us.add(latency)
                self.latency_window.add(latency)
            if verdict == LATE:
                self.counts['late_commands'] += 1
                if len(self.late_at) < 1000:
                    self.late_at.append((stamp - self.start_ns) // self.period)
            else:
                self.counts['on_time_commands'] += 1
            return
        self.counts['unpaired_commands'] += 1
        self.warn.warning(
            'unpaired', f'{self.what} command ignored: it answers no pending state '
            + ('(no state_stamp_ns in layout.dim[0].label)' if stamp is None else f'(state stamp {stamp})'))

    def on_ready(self, topic: str, msg: String) -> None:
        if topic in self.not_ready:
            self.not_ready.discard(topic)
            # any process may publish it
            self.node.get_logger().info(capped(f'{topic}: {msg.data or "ready"}'))

    def publish_state(self) -> None:
        if self.clock_pub is not None:
            publish_counted(self.clock_pub, Clock(clock=ns_stamp(self.t_ns)), self.counts, 'clock')
        self.pairing.published(self.t_ns, self.k)
        self.sent_wall[self.t_ns] = time.monotonic()
        if len(self.sent_wall) > self.pairing.window:
            del self.sent_wall[next(iter(self.sent_wall))]
        q, qd = self.measure(self.k, self.plant.q, self.plant.qd)
        publish_counted(self.state_pub, joint_state_msg(self.t_ns, self.joints, q, qd, self.plant.applied),
                        self.counts, 'states')

    def _set_hold(self, held: bool, why: str) -> None:
        """Enter or leave the safe action, and say so on feed_hold (trajectory time pauses)."""
        log = self.node.get_logger()
        if held:
            self.in_safe, self.hold_since = True, self.t_ns
            self.counts['feed_holds'] += 1
            log.warning(f'{why}: applying safe action {self.safe_action}, feed hold from '
                        f't={self.t_ns / 1e9:.3f} s')
            publish_counted(self.hold_pub, feed_hold_msg(True, self.t_ns, None,
                                                         f'safe action {self.safe_action}: {why}',
                                                         self.node.get_fully_qualified_name()),
                            self.counts, 'feed_hold_messages')
        else:
            since = self.hold_since if self.hold_since is not None else self.t_ns
            self.in_safe, self.hold_since = False, None
            log.info(f'{why}: resuming at t={self.t_ns / 1e9:.3f} s '
                     f'after {(self.t_ns - since) / 1e9:.3f} s held')
            publish_counted(self.hold_pub, feed_hold_msg(False, since, self.t_ns, why,
                                                         self.node.get_fully_qualified_name()),
                            self.counts, 'feed_hold_messages')

    def advance(self, tau: np.ndarray | None, why: str = 'no valid command') -> None:
        """One period with tau, or the safe action when tau is None."""
        dt = self.period / 1e9
        if tau is None:
            self.counts['safe_steps'] += 1
            if not self.in_safe:
                self._set_hold(True, why)
            if self.safe_action == 'brake':
                self.plant.qd = np.zeros_like(self.plant.qd)
                self.plant.applied = np.zeros_like(self.plant.q)
            else:
                effort = (-self.damping * self.plant.qd if self.safe_action == 'damping'
                          else np.zeros_like(self.plant.q))
                self.plant.step_effort(effort, dt)   # servo mode: the motors at 0 V
        else:
            if self.in_safe:
                self._set_hold(False, 'on-time command again')
            t0 = time.perf_counter()
            self.plant.step(tau, dt)
            self.step_wall.add((time.perf_counter() - t0) * 1e6)
            if self.plant.saturated:   # an effort beyond its limit, or (servo) a voltage
                self.counts['saturated_steps'] += 1
        self.k += 1
        self.t_ns = self.start_ns + self.k * self.period

    def wait_for_graph(self, executor: SingleThreadedExecutor) -> None:
        # /clock is volatile too: a recorder that matches it after the first step misses that tick
        next_note = time.monotonic() + 10.0
        while (self.state_pub.get_subscription_count() < self.wait_for
               or (self.clock_pub is not None
                   and self.clock_pub.get_subscription_count() < self.wait_for_clock)
               or self.not_ready):
            executor.spin_once(timeout_sec=0.02)
            if time.monotonic() > next_note:
                next_note += 10.0
                self.node.get_logger().info(
                    'waiting to start: '
                    f'{self.state_pub.get_subscription_count()}/{self.wait_for} state subscribers'
                    + (f', {self.clock_pub.get_subscription_count()}/{self.wait_for_clock} /clock'
                       if self.clock_pub is not None else '')
                    + (f', no message yet on {sorted(self.not_ready)}' if self.not_ready else ''))

    def spin(self, executor: SingleThreadedExecutor) -> int:
        self.wait_for_graph(executor)
        t0 = time.monotonic()
        try:
            if self.timing == 'lockstep':
                code = self.spin_lockstep(executor)
            else:
                code = self.spin_realtime(executor)
            self.completed = True
            # one line a user who started the nodes by hand can wait for (docs/safety.md)
            self.node.get_logger().info(
                f'done: {self.k} steps ({self.k * self.period / 1e9:g} s of plant.duration) in '
                f'{time.monotonic() - t0:.2f} s; stop the other nodes now, the recorder last')
            return code
        finally:
            self.stepping_wall_s = time.monotonic() - t0

    def _wait_for_answer(self, spinner: Any, timeout: float) -> bool:
        """Spin until the newest state has its command, at most timeout s (wall)."""
        deadline = time.monotonic() + timeout
        while not self.pairing.answered(self.t_ns) and self.rejected_for != self.t_ns:
            left = deadline - time.monotonic()
            if left <= 0:
                # a plant descheduled past its deadline (a stalled VM, SIGSTOP) would brake on an
                # answer its DDS threads deliver just after it runs again: a last short wait first
                spinner.spin_all(timeout_sec=LAST_WAIT_S)
                break
            spinner.spin_all(timeout_sec=min(0.1, left))  # a flood's queue in one wake-up
        return self.pairing.answered(self.t_ns)

    def spin_lockstep(self, spinner: Any) -> int:
        while True:
            self.publish_state()
            answered = self._wait_for_answer(spinner, self.command_timeout)
            if not answered and self.rejected_for != self.t_ns:
                self.counts['timeouts'] += 1
                self.warn.warning(
                    'timeout', f'lockstep: no command for step {self.k} within {self.command_timeout:g} s '
                    f'(wall); applying safe action {self.safe_action}')
            if self.last_step is not None and self.k >= self.last_step:
                return 0
            # lockstep applies only the answer to this very state: a late reply to an older one never is
            self.advance(self.pairing.select(0) if answered else None,
                         'invalid command' if self.rejected_for == self.t_ns
                         else 'no command within command_timeout')

    def spin_realtime(self, spinner: Any) -> int:
        self.start_ns = self.t_ns = self.node.get_clock().now().nanoseconds
        self.publish_state()
        if not self._wait_for_answer(spinner, self.start_timeout):
            self.node.get_logger().warning(f'no command for the first state within {self.start_timeout:g} s; '
                                           'starting the clock anyway')
        period_s = self.period / 1e9
        next_tick = time.monotonic() + period_s
        while self.last_step is None or self.k < self.last_step:
            remaining = next_tick - time.monotonic()
            if remaining > 0:
                spinner.spin_all(timeout_sec=remaining)
                continue
            self.tick_late_us.add(-remaining * 1e6)
            spinner.take_queued()  # what arrived while we were late counts for this tick
            # every elapsed period is integrated (the world does not stop), only the newest is published
            ticks = 1 + int(-remaining // period_s)
            if self.last_step is not None:
                ticks = min(ticks, self.last_step - self.k)
            next_tick += ticks * period_s
            self.counts['missed_ticks'] += ticks - 1
            age0 = self.pairing.age()
            for i in range(ticks):
                age = None if age0 is None else age0 + i
                usable = age is not None and age <= (0 if self.in_safe else self.max_late_periods)
                if usable and age:
                    self.counts['late_steps'] += 1
                elif not usable:
                    self.counts['timeouts'] += 1
                why = ('no command yet' if age is None else
                       f'newest command {age} periods old (max_late_periods {self.max_late_periods})')
                if (age != 0 or ticks > 1) and len(self.off_beat_at) < 1000:
                    self.off_beat_at.append(self.k)  # held, braked, or a missed tick's step
                self.advance(self.pairing.best[1] if usable and self.pairing.best else None, why)
            self.publish_state()
        # a last short spin so the final state's command is received (and counted)
        end = time.monotonic() + 0.05
        while time.monotonic() < end:
            spinner.spin_once(timeout_sec=0.01)
        return 0

    def close(self) -> None:
        stats: dict[str, Any] = dict(self.counts)
        stats['step_us'] = percentiles(self.step_wall)
        stats['command_latency_us'] = percentiles(self.latency_us)
        stats['tick_lateness_us'] = percentiles(self.tick_late_us)
        stats['late_at_states'] = self.late_at
        stats['off_beat_steps_at'] = self.off_beat_at
        stats['plant_mode'] = self.mode
        stats['position_limit_steps'] = self.plant.position_limit_steps  # beyond the URDF's limits
        stats['velocity_limit_steps'] = self.plant.velocity_limit_steps
        stats['on_time_fraction'] = self.counts['on_time_commands'] / max(self.counts['states'], 1)
        stats['stepping_wall_s'] = getattr(self, 'stepping_wall_s', None)
        stats['completed'] = self.completed
        stats['steps_planned'] = self.last_step
        stats['max_late_periods'] = self.max_late_periods
        write_stats(self.stats_file, stats)


def main(args: list[str] | None = None) -> int:
    return run('sim_plant', SimPlant, args)


if __name__ == '__main__':
    raise SystemExit(main())

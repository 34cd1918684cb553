"""sim_plant: the true manipulator, integrated by the core's RK4 plant, over ROS 2.

Publishes sensor_msgs/JointState on /joint_states (position, velocity, and the effort
applied over the step that led to this state) and takes std_msgs/Float64MultiArray on
/effort_controller/commands in model joint order, as ros2_control's effort forwarding
controller does.

Timing modes:
- realtime: a 200 Hz wall timer; each tick applies the newest command if it is fresher
  than command_timeout, else the safe action.
- lockstep: publishes /clock, then state k, and integrates step k only once the command
  for state k has arrived (at most command_timeout of wall time, then the safe action).

Start: stepping begins once `wait_for_subscribers` match /joint_states (and, in lockstep,
`wait_for_clock_subscribers` match /clock), and with `wait_for_ready` once a message has
arrived on each of those topics: the other nodes' latched ~/ready, each saying that its
side of every match is there too (common.ReadyAnnouncer; the runner sets both).

Safe actions: `brake` (hold position, zero velocity: brakes on), `zero_effort`, `damping`
(effort = -damping * qd). A bad command (wrong length, NaN/inf) is rejected and counted;
it never reaches the integrator.
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String

from robot_control.config import float_list
from robot_control.config import build_model, build_trajectory, param
from robot_control.nodes.common import (CLOCK_QOS, COMMAND_QOS, COMMAND_TOPIC, READY_QOS, STATE_PUB_QOS, STATE_TOPIC,
                                        declare, joint_state_msg, node_params, ns_stamp, percentiles, run,
                                        str_list, write_stats)
from robot_control.plant import Plant
from robot_control.simulate import period_ns
from robot_control.validation import ConfigError

SAFE_ACTIONS = ('brake', 'zero_effort', 'damping')
THROTTLE_S = 1.0


class SimPlant:
    def __init__(self, node: Node) -> None:
        self.node = node
        declare(node, 'case', '', 'Trajectory case whose start is the initial state (empty: trajectory.duration)')
        declare(node, 'wait_for_subscribers', 1, 'Start stepping once this many subscribers match /joint_states')
        declare(node, 'wait_for_clock_subscribers', 0, 'Lockstep: and this many match /clock (a recorder too)')
        declare(node, 'wait_for_ready', '', 'And a message on each of these topics (other nodes\' ~/ready)')
        declare(node, 'stats_file', '', 'Write counts and timing here (JSON) on exit')
        declare(node, 'plant.timing', 'realtime', 'realtime (wall-clock timer) or lockstep (waits for each command)')
        declare(node, 'plant.rate_hz', 200.0, 'Integration and publishing rate (Hz)')
        declare(node, 'plant.substeps', 10, 'RK4 substeps per period')
        declare(node, 'plant.duration', 0.0, 'Stop after this many seconds of simulated time (0: run until stopped)')
        declare(node, 'plant.command_timeout', 0.05, 'Seconds (wall) without a command before the safe action')
        declare(node, 'plant.safe_action', 'brake', 'brake | zero_effort | damping')
        declare(node, 'plant.damping', 10.0, 'Damping (N m s/rad) for the damping safe action')
        declare(node, 'plant.friction', True, 'Include the model friction in the plant')
        declare(node, 'plant.effort_limits', [0.0], 'Actuator limits (N m) per joint; [0.0]: the model\'s limits')
        params = node_params(node)
        model = build_model(params)
        if not bool(param(params, 'plant.friction', True, bool)) and model.description is not None:
            from dataclasses import replace
            desc = model.description
            model = type(model).from_description(replace(desc, joints=tuple(
                replace(j, friction_viscous=0.0, friction_coulomb=0.0) for j in desc.joints)))
        self.model = model
        self.joints = list(model.joint_names)
        self.timing = str(param(params, 'plant.timing', 'realtime', str))
        if self.timing not in ('realtime', 'lockstep'):
            raise ConfigError(f'plant.timing: expected realtime or lockstep, got {self.timing!r}')
        rate = float(param(params, 'plant.rate_hz', 200.0, (int, float)))
        if not rate > 0:
            raise ConfigError(f'plant.rate_hz: must be > 0, got {rate}')
        self.period = period_ns(rate)
        self.safe_action = str(param(params, 'plant.safe_action', 'brake', str))
        if self.safe_action not in SAFE_ACTIONS:
            raise ConfigError(f'plant.safe_action: expected one of {SAFE_ACTIONS}, got {self.safe_action!r}')
        self.damping = float(param(params, 'plant.damping', 10.0, (int, float)))
        self.timeout = float(param(params, 'plant.command_timeout', 0.05, (int, float)))
        duration = float(param(params, 'plant.duration', 0.0, (int, float)))
        if self.timeout <= 0 or duration < 0 or self.damping < 0:
            raise ConfigError('plant.command_timeout must be > 0, plant.duration and plant.damping >= 0')
        self.last_step = int(round(duration * 1e9 / self.period)) if duration > 0 else None
        self.wait_for = int(param(params, 'wait_for_subscribers', 1, int))
        self.wait_for_clock = int(param(params, 'wait_for_clock_subscribers', 0, int))
        ready_topics = str_list(params.get('wait_for_ready', ''), 'wait_for_ready')
        self.stats_file = str(param(params, 'stats_file', '', str))
        if 'initial_positions' in params.get('plant', {}):
            q0 = float_list(params, 'plant.initial_positions', model.dof)
            qd0 = None
        else:
            case = str(param(params, 'case', '', str)) or None
            start = build_trajectory(params, model, case).sample(0.0)
            q0, qd0 = start.q, start.qd
        limits = float_list(params, 'plant.effort_limits', default=[0.0])
        if limits.tolist() == [0.0]:
            limits = model.effort_limits
        elif limits.shape != (model.dof,) or not np.all(limits > 0):
            raise ConfigError(f'plant.effort_limits: expected {model.dof} positive values, got {limits.tolist()}')
        try:
            self.plant = Plant(model, q0, qd0, substeps=int(param(params, 'plant.substeps', 10, int)),
                               effort_limits=limits)
        except ValueError as exc:
            raise ConfigError(f'plant: {exc}') from None
        self.state_pub = node.create_publisher(JointState, STATE_TOPIC, STATE_PUB_QOS)
        self.clock_pub = node.create_publisher(Clock, '/clock', CLOCK_QOS) if self.timing == 'lockstep' else None
        node.create_subscription(Float64MultiArray, COMMAND_TOPIC, self.on_command, COMMAND_QOS)
        self.not_ready = set(ready_topics)
        for topic in ready_topics:
            try:
                node.create_subscription(String, topic, lambda msg, t=topic: self.on_ready(t, msg), READY_QOS)
            except Exception as exc:  # an invalid topic name
                raise ConfigError(f'wait_for_ready: {exc}') from None
        self.command: np.ndarray | None = None
        self.command_wall = 0.0
        self.responses = 0   # commands received, valid or not (lockstep handshake)
        self.counts = {'states': 0, 'commands': 0, 'rejected_commands': 0, 'safe_steps': 0, 'timeouts': 0,
                       'clock': 0}
        self.step_wall: list[float] = []
        self.k = 0
        self.t_ns = 0
        self.in_safe = False
        node.get_logger().info(f'{self.timing} plant, {len(self.joints)} joints, {rate:g} Hz, '
                               f'safe action {self.safe_action}')

    def on_command(self, msg: Float64MultiArray) -> None:
        self.responses += 1
        data = np.asarray(msg.data, dtype=float)
        if data.shape != (len(self.joints),) or not np.all(np.isfinite(data)):
            self.counts['rejected_commands'] += 1
            why = (f'{data.shape[0]} values for {len(self.joints)} joints' if data.shape != (len(self.joints),)
                   else 'NaN or inf values')
            self.node.get_logger().warning(f'effort command rejected ({why}); applying safe action '
                                           f'{self.safe_action}', throttle_duration_sec=THROTTLE_S)
            self.command = None
            return
        self.counts['commands'] += 1
        self.command, self.command_wall = data, time.monotonic()

    def on_ready(self, topic: str, msg: String) -> None:
        if topic in self.not_ready:
            self.not_ready.discard(topic)
            self.node.get_logger().info(f'{topic}: {msg.data or "ready"}')

    def publish_state(self) -> None:
        if self.clock_pub is not None:
            self.clock_pub.publish(Clock(clock=ns_stamp(self.t_ns)))
            self.counts['clock'] += 1
        self.state_pub.publish(joint_state_msg(self.t_ns, self.joints, self.plant.q, self.plant.qd,
                                               self.plant.applied))
        self.counts['states'] += 1

    def advance(self, tau: np.ndarray | None) -> None:
        """One period with tau, or the safe action when tau is None."""
        dt = self.period / 1e9
        if tau is None:
            self.counts['safe_steps'] += 1
            if not self.in_safe:
                self.in_safe = True
                self.node.get_logger().warning(f'no valid command: applying safe action {self.safe_action}')
            if self.safe_action == 'brake':
                self.plant.qd = np.zeros_like(self.plant.qd)
                self.plant.applied = np.zeros_like(self.plant.q)
            else:
                effort = -self.damping * self.plant.qd if self.safe_action == 'damping' else np.zeros_like(self.plant.q)
                self.plant.step(effort, dt)
        else:
            if self.in_safe:
                self.in_safe = False
                self.node.get_logger().info('valid commands again: resuming')
            t0 = time.perf_counter()
            self.plant.step(tau, dt)
            self.step_wall.append((time.perf_counter() - t0) * 1e6)
        self.k += 1
        self.t_ns = self.k * self.period

    def wait_for_graph(self, executor: SingleThreadedExecutor) -> None:
        # /clock is volatile too: a recorder that matches it after the first step misses that tick
        next_note = time.monotonic() + 10.0
        while (self.state_pub.get_subscription_count() < self.wait_for
               or (self.clock_pub is not None and self.clock_pub.get_subscription_count() < self.wait_for_clock)
               or self.not_ready):
            executor.spin_once(timeout_sec=0.02)
            if time.monotonic() > next_note:
                next_note += 10.0
                self.node.get_logger().info(
                    f'waiting to start: {self.state_pub.get_subscription_count()}/{self.wait_for} state subscribers'
                    + (f', {self.clock_pub.get_subscription_count()}/{self.wait_for_clock} /clock'
                       if self.clock_pub is not None else '')
                    + (f', no message yet on {sorted(self.not_ready)}' if self.not_ready else ''))

    def spin(self, executor: SingleThreadedExecutor) -> int:
        self.wait_for_graph(executor)
        t0 = time.monotonic()
        try:
            if self.timing == 'lockstep':
                return self.spin_lockstep(executor)
            return self.spin_realtime(executor)
        finally:
            self.stepping_wall_s = time.monotonic() - t0

    def spin_lockstep(self, executor: SingleThreadedExecutor) -> int:
        while True:
            seen = self.responses
            self.command = None
            self.publish_state()
            deadline = time.monotonic() + self.timeout
            while self.responses == seen and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=max(0.0, min(0.1, deadline - time.monotonic())))
            if self.responses == seen:
                self.counts['timeouts'] += 1
                self.node.get_logger().warning(
                    f'lockstep: no command for step {self.k} within {self.timeout:g} s (wall); '
                    f'applying safe action {self.safe_action}', throttle_duration_sec=THROTTLE_S)
            if self.last_step is not None and self.k >= self.last_step:
                return 0
            self.advance(self.command)

    def spin_realtime(self, executor: SingleThreadedExecutor) -> int:
        clock = self.node.get_clock()
        start = clock.now().nanoseconds
        self.t_ns = start
        self.publish_state()
        period_s = self.period / 1e9
        next_tick = time.monotonic() + period_s
        while self.last_step is None or self.k < self.last_step:
            remaining = next_tick - time.monotonic()
            if remaining > 0:
                executor.spin_once(timeout_sec=remaining)
                continue
            next_tick += period_s
            fresh = self.command is not None and time.monotonic() - self.command_wall <= self.timeout
            if self.command is not None and not fresh:
                self.counts['timeouts'] += 1
            self.advance(self.command if fresh else None)
            # stamp = the simulated instant of this state (start + k T), not the tick's wall time
            self.t_ns = start + self.k * self.period
            self.publish_state()
        # a last short spin so the final state's command is received (and counted)
        end = time.monotonic() + 0.05
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        return 0

    def close(self) -> None:
        stats: dict[str, Any] = dict(self.counts)
        stats['step_us'] = percentiles(self.step_wall)
        stats['stepping_wall_s'] = getattr(self, 'stepping_wall_s', None)
        write_stats(self.stats_file, stats)


def main(args: list[str] | None = None) -> int:
    return run('sim_plant', SimPlant, args)


if __name__ == '__main__':
    raise SystemExit(main())

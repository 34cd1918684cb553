"""bag_recorder: records topics, serialized as received, into a rosbag2 MCAP directory.

Subscriptions are raw (CDR bytes are written untouched), and each message keeps its DDS
reception time as log time, so the recorder can take messages in batches (every
`batch_period`) instead of waking for each of the five messages a control step makes.
Chunks are closed every `flush_period` seconds, so a SIGKILL loses at most that much; SIGINT
or SIGTERM take what is still queued, finish the file and write metadata.yaml.

A full disk (any failed write): the recorder stops recording, finishes what was saved, logs
one error line and exits with code 1. It is off the control loop: a hand-started stack keeps
controlling; the runner ends its run. With `announce_ready` it takes part in the start
barrier. See docs/bags.md (the recorder), docs/health.md (a full disk) and
docs/architecture.md (start-up barrier).
"""
from __future__ import annotations

import json
import os
import struct
import time
from pathlib import Path
from typing import Any

from rclpy.node import Node
from rclpy.qos import QoSProfile, qos_profile_parameter_events
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from robot_control.bag import BagReader, BagWriter, QosProfile
from robot_control.bag.tf import TF_NAME, TF_TYPE, TfThrottle, tf_message
from robot_control.bag.writer import BagWriteError
from robot_control.core.validation import ConfigError
from robot_control.params.schema import SCHEMA
from robot_control.ros.diagnostics import DIAGNOSTICS_NAME, DIAGNOSTICS_QOS, Diagnostics, Threshold, Window
from robot_control.ros.live_params import LiveParameters
from robot_control.ros.messages import message_class
from robot_control.ros.names import (
    CLOCK_QOS,
    COMMAND_NAME,
    COMMAND_QOS,
    FEED_HOLD_QOS,
    FEED_HOLD_TOPIC,
    POSITION_COMMAND_NAME,
    ROBOT_DESCRIPTION_NAME,
    ROBOT_DESCRIPTION_QOS,
    SETPOINT_NAME,
    SETPOINT_SUB_QOS,
    STATE_NAME,
    STATE_QOS,
)
from robot_control.ros.node_params import declare_parameters, node_params
from robot_control.ros.spin import ReadyAnnouncer, ignore_sigint_during, run, write_stats

#: rclpy's parameter events (global, not namespaced). Only changes are recorded (a set at runtime: changed or
#: deleted parameters), of the nodes in the recorder's own namespace: not every node's start-up
#: declarations, and not another stack's sets on the same domain.
PARAMETER_EVENTS = '/parameter_events'
PARAMETER_EVENTS_QOS = qos_profile_parameter_events

# The stack's topics, as its nodes name them (relative: resolved in the recorder's own namespace
# and through its remaps, like the nodes' own): name -> (type, the QoS to subscribe with).
# `tracking_error` stands for the controller's ~/tracking_error, `<controller_name>/tracking_error`.
STACK_TOPICS: dict[str, tuple[str, QoSProfile]] = {
    STATE_NAME: ('sensor_msgs/msg/JointState', STATE_QOS),
    COMMAND_NAME: ('std_msgs/msg/Float64MultiArray', COMMAND_QOS),
    POSITION_COMMAND_NAME: ('std_msgs/msg/Float64MultiArray', COMMAND_QOS),
    SETPOINT_NAME: ('trajectory_msgs/msg/JointTrajectory', SETPOINT_SUB_QOS),
    'tracking_error': ('sensor_msgs/msg/JointState', STATE_QOS),
    'controller_state': ('trajectory_msgs/msg/JointTrajectory', STATE_QOS),
    'parameter_estimate': ('std_msgs/msg/Float64MultiArray', STATE_QOS),
    '/clock': ('rosgraph_msgs/msg/Clock', CLOCK_QOS),
    FEED_HOLD_TOPIC: ('diagnostic_msgs/msg/DiagnosticArray', FEED_HOLD_QOS),
    DIAGNOSTICS_NAME: ('diagnostic_msgs/msg/DiagnosticArray', DIAGNOSTICS_QOS),
    PARAMETER_EVENTS: ('rcl_interfaces/msg/ParameterEvent', PARAMETER_EVENTS_QOS),
    ROBOT_DESCRIPTION_NAME: ('std_msgs/msg/String', ROBOT_DESCRIPTION_QOS),
}
#: States recorded before the robot description came, kept for their /tf (then written in order).
MAX_PENDING_TF = 10_000
#: Not recorded unless `topics` asks for them: /clock, which only lockstep publishes, diagnostics,
#: which come on wall time (the runner asks for them: its bags have them), the servo's position
#: references, which only a plant.mode servo run has (the runner asks for them), and the
#: controller's ~/controller_state, whose every field the bag holds already (reference: the
#: setpoints; feedback: the states; error and output: ~/tracking_error): ask for it by name; so for
#: ~/parameter_estimate, which only adaptive_computed_torque publishes (the runner asks for it then).
NOT_BY_DEFAULT = ('/clock', DIAGNOSTICS_NAME, POSITION_COMMAND_NAME, 'controller_state', 'parameter_estimate')
#: Recorded unless `topics` says otherwise: the default of `topics` in params/parameters.yaml, which
#: is every stack topic but NOT_BY_DEFAULT (test_params_schema checks it)
DEFAULT_TOPICS = list(SCHEMA['topics'].default)
#: How often (s, wall) the recorder looks for other controllers' ~/tracking_error in the graph.
DISCOVERY_PERIOD = 0.5


def header_stamp(data: bytes) -> int | None:
    """header.stamp in ns of a CDR message that starts with a std_msgs/Header (None if too short)."""
    if len(data) < 12:
        return None
    sec, nsec = struct.unpack_from('<iI' if data[1] == 1 else '>iI', data, 4)
    return int(sec * 1_000_000_000 + nsec)


class BagRecorder:
    def __init__(self, node: Node) -> None:
        self.node = node
        declare_parameters(node, 'bag_recorder')
        params = node_params(node, 'bag_recorder')
        path = str(params['bag_path'])   # declared and checked by node_params, as all below
        if not path:
            raise ConfigError('bag_path: missing (the bag directory to create)')
        wanted = list(params['topics'])
        ctl = str(params['controller_name'])

        def resolve(name: str) -> str:  # as this node resolves it: namespace and remaps applied
            return node.resolve_topic_name(f'{ctl}/{name}' if name in ('tracking_error', 'controller_state',
                                                                       'parameter_estimate') else name)

        try:
            stack = {resolve(k): v for k, v in STACK_TOPICS.items()}
            resolved = [resolve(t) for t in wanted]
        except Exception as exc:  # an invalid name: one line, exit 2
            raise ConfigError(f'topics/controller_name: {str(exc).splitlines()[0]}') from None
        unknown = [t for t, r in zip(wanted, resolved, strict=True) if r not in stack]
        if unknown:
            raise ConfigError(f'topics: {unknown} are not stack topics {sorted(stack)}')
        topics = list(dict.fromkeys(resolved))
        self.types = {t: stack[t][0] for t in topics}
        flush = float(params['flush_period'])
        self.batch_period = float(params['batch_period'])
        if not 0 <= self.batch_period < flush:
            raise ConfigError(f'batch_period: must be >= 0 s and below flush_period ({flush:g} s), '
                              f'got {self.batch_period}')
        self.stats_file = str(params['stats_file'])
        self.expected_file = str(params['expected_counts_file'])
        self.expected_timeout = float(params['expected_counts_timeout'])
        self.expected: dict[str, int] | None = None
        self.expected_deadline = 0.0
        self.started_wall = time.time()
        try:
            self.writer = BagWriter(path, custom_data={'recorder': 'robot_control'})
        except ValueError as exc:
            raise ConfigError(f'bag_path: {exc}') from None
        except OSError as exc:  # unwritable, or under a file: the user's parameter, not a crash
            raise ConfigError(f'bag_path: cannot create {path!r}: {exc.strerror or exc}') from None
        self.last_log: dict[str, int] = {}  # newest log time per topic; a topic in it has its channel
        self.subs: dict[str, Any] = {}
        for topic in topics:
            self._subscribe(topic, *stack[topic])
        # every other controller's ~/tracking_error in our namespace too (a second controller, switched
        # to later: docs/lifecycle.md), found in the graph while recording
        self.discover = resolve('tracking_error') in topics
        self.next_discovery = 0.0
        self.live = LiveParameters.none_live(node, 'bag_recorder')   # nothing here is live
        self.ready = ReadyAnnouncer(node, list(self.subs.values()), bool(params['announce_ready']))
        node.create_timer(flush, self.flush)
        self.spinner: Any = None
        self.state_topic = resolve(STATE_NAME)
        # /tf: each recorded state's link transforms, once the robot description has come
        self.description_topic = resolve(ROBOT_DESCRIPTION_NAME)
        self.record_tf = self.description_topic in topics
        self.tf_topic = resolve(TF_NAME)   # /tf in the root namespace; a namespaced stack keeps its own
        self.links: Any = None
        self.pending_tf: list[tuple[bytes, int, int]] = []   # (state, log time, its stamp)
        self.tf_throttle = TfThrottle(float(params['tf_frequency']))
        # header stamps of the first and newest state given to the writer
        self.first_state_ns: int | None = None
        self.newest_state_ns: int | None = None
        self.failure: BagWriteError | None = None
        self.dropped = 0  # messages not recorded once writing had stopped
        self.window = Window()
        self.diagnostics = Diagnostics(node, self.health, [
            Threshold('out_of_space', 0, 0.5), Threshold('dropped', 0, 0.5)])
        node.get_logger().info(f'recording {topics} to {path}')

    def _subscribe(self, topic: str, type_name: str, offered: QoSProfile) -> Any:
        # same reliability/durability as offered, but deep: the recorder must drop nothing,
        # since it takes what is queued only every batch_period
        qos = QoSProfile(depth=10000, reliability=offered.reliability, durability=offered.durability)
        self.types[topic] = type_name
        self.subs[topic] = self.node.create_subscription(
            message_class(type_name), topic, lambda data, info, t=topic: self.on_message(t, data, info), qos,
            raw=True)
        return self.subs[topic]

    def discover_controllers(self) -> None:
        """Subscribe to the ~/tracking_error of every controller of our namespace not recorded yet."""
        ns = self.node.get_namespace().rstrip('/')
        for name, types in self.node.get_topic_names_and_types():
            node = name[len(ns) + 1:-len('/tracking_error')]
            if (name not in self.subs and name.startswith(ns + '/') and name.endswith('/tracking_error')
                    and node and '/' not in node and types == [STACK_TOPICS['tracking_error'][0]]):
                sub = self._subscribe(name, *STACK_TOPICS['tracking_error'])
                if self.spinner is not None and hasattr(self.spinner, 'add_subscription'):
                    self.spinner.add_subscription(sub)
                self.node.get_logger().info(f'recording {name} too (another controller)')

    def health(self) -> dict[str, Any]:
        """/diagnostics figures: messages written per second (wall); out of space is an ERROR."""
        self.window.tick()
        return {'message_rate_hz': self.window.rate('messages', self.writer.message_count),
                'messages_total': self.writer.message_count, 'out_of_space': int(self.failure is not None),
                'dropped': self.window.delta('dropped', self.dropped)}

    def on_message(self, topic: str, data: bytes, info: dict[str, Any] | None = None) -> None:
        if self.failure is not None:
            self.dropped += 1
            return
        if topic == PARAMETER_EVENTS and not self._own_change(data):
            return
        try:
            self._record(topic, data, info)
        except BagWriteError as exc:
            self._stop_recording(exc)

    def _own_change(self, data: bytes) -> bool:
        """A parameter event that changes or deletes parameters of a node in our namespace."""
        from rcl_interfaces.msg import ParameterEvent
        try:
            ev = deserialize_message(data, ParameterEvent)
        except Exception:  # noqa: BLE001 - not ours to judge: a malformed one is not recorded
            return False
        ns = self.node.get_namespace().rstrip('/')
        return (bool(ev.changed_parameters or ev.deleted_parameters)
                and (not ns or ev.node.startswith(ns + '/')))

    def flush(self) -> None:
        try:
            self.writer.flush()
        except BagWriteError as exc:
            self._stop_recording(exc)

    def _stop_recording(self, exc: BagWriteError) -> None:
        self.failure = exc  # spin() returns, run() calls close(), which finishes the bag

    def _record(self, topic: str, data: bytes, info: dict[str, Any] | None) -> None:
        if topic not in self.last_log:
            # a topic's channel is created on its first message, with the offered QoS of its
            # publishers read from the graph, as rosbag2 does
            try:
                offered = [QosProfile.from_rclpy(pub.qos_profile)
                           for pub in self.node.get_publishers_info_by_topic(topic)]
            except Exception:  # noqa: BLE001 - after shutdown the graph is gone; the data is not
                offered = []
            self.writer.add_topic(topic, self.types[topic], offered)
        received = int(info.get('received_timestamp') or 0) if info else 0
        sent = int(info.get('source_timestamp') or 0) if info else 0
        # a sample re-sent after a loss arrives after newer ones but is delivered before
        # them: keep each topic's log times in delivery (sequence) order
        log_time = max(received or time.time_ns(), self.last_log.get(topic, 0))
        self.last_log[topic] = log_time
        stamp = header_stamp(data) if topic == self.state_topic else None
        if stamp is not None:
            self.newest_state_ns = stamp
            if self.first_state_ns is None:
                self.first_state_ns = self.newest_state_ns
        self.writer.write(topic, data, log_time, sent or log_time)
        if self.record_tf:
            if topic == self.description_topic:
                self._take_description(data)
            elif stamp is not None:
                if self.links is None:
                    if len(self.pending_tf) < MAX_PENDING_TF:
                        self.pending_tf.append((data, log_time, stamp))
                else:
                    self._write_tf(data, log_time, stamp)

    def _take_description(self, data: bytes) -> None:
        """Build the link transforms from the URDF; then the /tf of the states that came before."""
        from robot_control.core.urdf import LinkTransforms  # Pinocchio: only once a description comes
        try:
            self.links = LinkTransforms(deserialize_message(data, String).data)
        except Exception as exc:  # noqa: BLE001 - a foreign or broken URDF: the bag goes on without /tf
            self.record_tf = False
            self.node.get_logger().warning(f'robot_description does not parse, no /tf recorded: '
                                           f'{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}')
            return
        pending, self.pending_tf = self.pending_tf, []
        for state, log_time, stamp in pending:
            self._write_tf(state, log_time, stamp)

    def _write_tf(self, state: bytes, log_time: int, stamp: int) -> None:
        if not self.tf_throttle.due(stamp):
            return   # decided before the state is deserialised: most of a skipped state's cost
        try:
            msg = deserialize_message(state, JointState)
        except Exception:  # noqa: BLE001 - not a state to draw; the state itself is recorded
            return
        tf = self.tf_topic
        if tf not in self.last_log:
            self.writer.add_topic(tf, TF_TYPE, [QosProfile()])
        self.last_log[tf] = max(log_time, self.last_log.get(tf, 0))
        self.writer.write(tf, tf_message(stamp, self.links.of(list(msg.name), list(msg.position))),
                          self.last_log[tf], log_time)

    def spin(self, spinner: Any) -> int:
        self.spinner = spinner
        while self.failure is None:
            self.ready.poll()
            if self.discover and time.monotonic() >= self.next_discovery:
                self.next_discovery = time.monotonic() + DISCOVERY_PERIOD
                self.discover_controllers()
            spinner.drain(timeout_sec=0.1)
            if self.expected_file and self._runner_done():
                return 0
            if self.batch_period:
                spinner.sleep(self.batch_period)   # services answered meanwhile
        return 1

    def close(self) -> None:
        def finish() -> None:
            if self.spinner is not None:  # what arrived before the shutdown is still queued
                try:
                    self.spinner.take_queued()
                except Exception as exc:  # noqa: BLE001 - the bag must still be finished
                    self.node.get_logger().warning(f'could not take the last queued messages: {exc}')
            try:
                self.writer.close()
            except BagWriteError as exc:  # not even the summary fitted: the file is a valid prefix
                self.failure = self.failure or exc
            stats: dict[str, Any] = {'topics': self.writer.topic_counts,
                                     'messages': self.writer.message_count,
                                     'finalised': self.writer.finalised}
            if self.failure is not None:
                stats.update(failure=self.failure_line(), dropped_after_failure=self.dropped)
            try:
                write_stats(self.stats_file, stats)
            except OSError as exc:  # e.g. on the same full disk: the bag matters more
                self.node.get_logger().warning(f'stats_file: {exc.strerror or exc}')
        ignore_sigint_during(finish)
        if self.failure is not None:
            self.node.get_logger().error(self.failure_line())
        self.node.get_logger().info(f'bag closed: {self.writer.message_count} messages')

    def _runner_done(self) -> bool:
        """The runner's ending: once its expected_counts_file appears (newer than our start), True
        when the bag holds every message it names, or expected_counts_timeout after it appeared.
        The publishers have stopped by then; their last messages may still be on their way."""
        if self.expected is None:
            try:
                if os.stat(self.expected_file).st_mtime < self.started_wall:
                    return False   # another run's
                counts = json.loads(Path(self.expected_file).read_text())
            except (OSError, ValueError):
                return False   # not there yet (or half written: the runner renames it into place)
            self.expected = {t: int(n) for t, n in counts.items() if t in self.subs}
            self.expected_deadline = time.monotonic() + self.expected_timeout
        have = self.writer.topic_counts
        missing = {t: n - have.get(t, 0) for t, n in self.expected.items() if have.get(t, 0) < n}
        if missing and time.monotonic() < self.expected_deadline:
            return False
        if missing:
            self.node.get_logger().warning(
                f'stopping without {missing} of the messages published (waited {self.expected_timeout:g} s)')
        return True

    def failure_line(self) -> str:
        """One line: what stopped the recording, when (state stamps), what the bag holds."""
        exc = self.failure
        assert exc is not None
        what = 'out of disk space' if exc.disk_full else f'write failed ({exc})'
        at = '' if self.newest_state_ns is None else f' at state stamp {self._stamp(self.newest_state_ns)}'
        saved = self._newest_saved_state()
        upto = '' if saved is None else f', states up to stamp {self._stamp(saved)}'
        state = ('finalised' if self.writer.finalised else
                 f'not finalised: `robot-control bag reindex {self.writer.path}` '
                 'recovers it once there is room')
        return (f'{what}{at}: stopped recording; saved {exc.saved_messages} messages{upto} in '
                f'{self.writer.path} ({state}); {self.dropped} later messages not recorded')

    def _stamp(self, ns: int) -> str:
        """'1797398173.516 s (4.210 s after the first state)': realtime stamps are wall clock."""
        first = self.first_state_ns
        return f'{ns / 1e9:.3f} s' + ('' if first is None else f' ({(ns - first) / 1e9:.3f} s after the '
                                                               'first state)')

    def _newest_saved_state(self) -> int | None:
        """The newest state stamp the bag holds (read back: only on a failure)."""
        try:
            with BagReader(self.writer.path) as reader:
                newest = None
                for m in reader.messages():
                    stamp = header_stamp(m.data) if m.topic == self.state_topic else None
                    if stamp is not None:
                        newest = max(newest or 0, stamp)
                return newest
        except Exception:  # noqa: BLE001 - the line is still worth saying without it
            return None


def main(args: list[str] | None = None) -> int:
    return run('bag_recorder', BagRecorder, args)


if __name__ == '__main__':
    raise SystemExit(main())

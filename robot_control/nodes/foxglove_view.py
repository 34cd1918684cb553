"""robot-control view: a live Foxglove view of a running stack (foxglove-sdk's WebSocket server).

It joins the stack's domain and namespace as a reader, like the recorder, and serves:
- the stack's topics as ROS 2 channels: the readers' CDR bytes as they came, with the ros2msg
  schemas rosbag2 writes;
- the arm: `robot_description`, `tf` (tf2_msgs/TFMessage, each link's transform from
  Pinocchio's forward kinematics of every state, stamped with it) and `tip_paths`, a
  foxglove.SceneUpdate with the desired and the actual tip path.

It is never on the control loop. Messages pass from the DDS thread to the sender thread through
a bounded queue that drops its oldest (counted), and foxglove-sdk keeps a bounded backlog per
browser that drops its oldest too, so a slow or vanished browser never holds a reader back.
docs/view.md has the how-to, the layout and the measurements.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory

from robot_control.bag.msgdefs import message_definition
from robot_control.bag.tf import TF_NAME, TF_TYPE, tf_message
from robot_control.core.validation import capped
from robot_control.ros import env as ros_env
from robot_control.ros.diagnostics import DIAGNOSTICS_NAME, DIAGNOSTICS_QOS
from robot_control.ros.messages import message_class
from robot_control.ros.names import (
    COMMAND_NAME,
    COMMAND_QOS,
    FEED_HOLD_QOS,
    FEED_HOLD_TOPIC,
    GOAL_STATUS_QOS,
    POSITION_COMMAND_NAME,
    ROBOT_DESCRIPTION_NAME,
    ROBOT_DESCRIPTION_QOS,
    SETPOINT_NAME,
    SETPOINT_SUB_QOS,
    STATE_NAME,
    STATE_QOS,
    TRACKING_ERROR_NAME,
)

__all__ = ['VIEW_TOPICS', 'TIP_PATHS_NAME', 'DEFAULT_PORT', 'QUEUE_DEPTH', 'View', 'main']

#: What the view forwards (relative names, resolved in --namespace): type and the writer's QoS,
#: whose reliability and durability the view's readers take.
VIEW_TOPICS: dict[str, tuple[str, QoSProfile]] = {
    STATE_NAME: ('sensor_msgs/msg/JointState', STATE_QOS),
    COMMAND_NAME: ('std_msgs/msg/Float64MultiArray', COMMAND_QOS),
    POSITION_COMMAND_NAME: ('std_msgs/msg/Float64MultiArray', COMMAND_QOS),
    SETPOINT_NAME: ('trajectory_msgs/msg/JointTrajectory', SETPOINT_SUB_QOS),
    TRACKING_ERROR_NAME: ('sensor_msgs/msg/JointState', STATE_QOS),
    'computed_torque_controller/parameter_estimate': ('std_msgs/msg/Float64MultiArray', STATE_QOS),
    FEED_HOLD_TOPIC: ('diagnostic_msgs/msg/DiagnosticArray', FEED_HOLD_QOS),
    DIAGNOSTICS_NAME: ('diagnostic_msgs/msg/DiagnosticArray', DIAGNOSTICS_QOS),
    'trajectory_publisher/goal_status': ('diagnostic_msgs/msg/DiagnosticStatus', GOAL_STATUS_QOS),
    ROBOT_DESCRIPTION_NAME: ('std_msgs/msg/String', ROBOT_DESCRIPTION_QOS),
}
TIP_PATHS_NAME = 'tip_paths'
#: Foxglove's default port.
DEFAULT_PORT = 8765
#: Messages between the DDS thread and the sender: 10 s of the stack's topics at 200 Hz.
QUEUE_DEPTH = 10_000
#: Each browser's backlog in foxglove-sdk (its default is 1024): 2 s of every channel at 200 Hz.
CLIENT_BACKLOG = 2048
#: Points kept per tip path, and how often the scene is sent again (wall seconds).
PATH_POINTS = 2000
SCENE_PERIOD_S = 0.1


def _reader_qos(offered: QoSProfile) -> QoSProfile:
    # the recorder's kind: the writer's reliability and durability, and deep
    return QoSProfile(depth=1000, reliability=offered.reliability, durability=offered.durability)


class _Listener:
    """foxglove-sdk's server listener: a new subscriber to the description gets it again."""

    def __init__(self, view: View) -> None:
        self.view = view

    def on_subscribe(self, client: Any, channel: Any) -> None:
        if channel.topic == self.view.description_topic:
            self.view.resend_description.set()

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        pass


class View:
    """The readers, the channels and the sender thread; `close()` stops them and writes stats."""

    def __init__(self, node: Any, host: str, port: int, stats_file: str = '') -> None:
        import foxglove
        from foxglove.channels import SceneUpdateChannel
        self.node, self.stats_file = node, stats_file
        self.queue: deque[tuple[str, bytes, int]] = deque(maxlen=QUEUE_DEPTH)
        self.wake = threading.Event()
        self.stop = threading.Event()
        self.resend_description = threading.Event()
        self.counts: dict[str, int] = {}
        self.dropped = 0
        self.tf_sets = self.scene_updates = 0
        self.description: bytes | None = None
        self.pending: list[tuple[bytes, int]] = []   # states before the description
        self.links: Any = None
        self.tip = ''
        self.actual: deque[tuple[float, float, float]] = deque(maxlen=PATH_POINTS)
        self.desired: deque[tuple[float, float, float]] = deque(maxlen=PATH_POINTS)
        self.next_scene = 0.0
        resolve = node.resolve_topic_name
        self.state_topic, self.setpoint_topic = resolve(STATE_NAME), resolve(SETPOINT_NAME)
        self.description_topic = resolve(ROBOT_DESCRIPTION_NAME)
        self.channels: dict[str, Any] = {}
        self.subs = []
        for name, (type_name, offered) in VIEW_TOPICS.items():
            topic = resolve(name)
            self.channels[topic] = self._channel(foxglove, topic, type_name)
            self.counts[topic] = 0
            self.subs.append(node.create_subscription(
                message_class(type_name), topic, lambda data, t=topic: self._on_message(t, data),
                _reader_qos(offered), raw=True))
        self.tf_topic = resolve(TF_NAME)
        self.tf_channel = self._channel(foxglove, self.tf_topic, TF_TYPE)
        self.scene_channel = SceneUpdateChannel(resolve(TIP_PATHS_NAME))
        self.server = foxglove.start_server(
            name=f'robot_control {node.get_namespace()}', host=host, port=port,
            message_backlog_size=CLIENT_BACKLOG, server_listener=_Listener(self))
        self.sender = threading.Thread(target=self._send_loop, name='foxglove_view sender', daemon=True)
        self.sender.start()

    @staticmethod
    def _channel(foxglove: Any, topic: str, type_name: str) -> Any:
        schema = foxglove.Schema(name=type_name, encoding='ros2msg',
                                 data=message_definition(type_name).encode())
        return foxglove.Channel(topic, schema=schema, message_encoding='cdr')

    def _on_message(self, topic: str, data: bytes) -> None:
        """DDS thread: queue and go (the oldest falls out of a full queue, counted)."""
        if len(self.queue) == QUEUE_DEPTH:
            self.dropped += 1
        self.queue.append((topic, data, time.time_ns()))
        self.wake.set()

    def _send_loop(self) -> None:
        while not self.stop.is_set():
            try:
                topic, data, log_time = self.queue.popleft()
            except IndexError:
                self.wake.wait(0.05)
                self.wake.clear()
                self._between()
                continue
            try:
                self._send(topic, data, log_time)
            except Exception as exc:  # noqa: BLE001 - one bad message never stops the view
                self.node.get_logger().warning(f'{topic}: not forwarded: {exc}')
            self._between()

    def _between(self) -> None:
        """After each message and when idle: the description to a new subscriber, the scene."""
        if self.resend_description.is_set() and self.description is not None:
            self.resend_description.clear()
            self.channels[self.description_topic].log(self.description, log_time=time.time_ns())
        self._maybe_scene()

    def _send(self, topic: str, data: bytes, log_time: int) -> None:
        self.channels[topic].log(data, log_time=log_time)
        self.counts[topic] += 1
        if topic == self.description_topic:
            self._take_description(data)
            pending, self.pending = self.pending, []
            for state, t in pending if self.links is not None else ():
                self._transforms(state, t)
        elif topic == self.state_topic:
            if self.links is None:
                if self.description is None and len(self.pending) < PATH_POINTS:
                    self.pending.append((data, log_time))   # the description may come second
                return
            self._transforms(data, log_time)
        elif self.links is None:
            return
        elif topic == self.setpoint_topic:
            sp = deserialize_message(data, JointTrajectory)
            for pt in sp.points:   # a top-up of the stream: one message, its points in time order
                self.links.of(list(sp.joint_names), list(pt.positions))
                self.desired.append(tuple(float(x) for x in self.links.position(self.tip)))

    def _transforms(self, data: bytes, log_time: int) -> None:
        msg = deserialize_message(data, JointState)
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        self.tf_channel.log(tf_message(stamp, self.links.of(list(msg.name), list(msg.position))),
                            log_time=log_time)
        self.tf_sets += 1
        self.actual.append(tuple(float(x) for x in self.links.position(self.tip)))

    def _take_description(self, data: bytes) -> None:
        from robot_control.core.urdf import LinkTransforms
        self.description = data
        try:
            self.links = LinkTransforms(deserialize_message(data, String).data)
        except Exception as exc:  # noqa: BLE001 - a broken URDF: the topics are still forwarded
            self.links = None
            self.node.get_logger().warning(f'robot_description does not parse, no tf: '
                                           f'{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}')
            return
        self.tip = self.links.leaf()

    def _maybe_scene(self) -> None:
        now = time.monotonic()
        if self.links is None or now < self.next_scene or not self.actual:
            return
        self.next_scene = now + SCENE_PERIOD_S
        from foxglove.messages import Color, LinePrimitive, Point3, SceneEntity, SceneUpdate

        def line(points: deque[tuple[float, float, float]], color: Color) -> Any:
            return LinePrimitive(thickness=4.0, scale_invariant=True, color=color,
                                 points=[Point3(x=x, y=y, z=z) for x, y, z in points])
        entity = SceneEntity(frame_id=self.links.root, id='tip_paths', lines=[
            line(self.desired, Color(r=0.1, g=0.7, b=0.1, a=1.0)),
            line(self.actual, Color(r=0.9, g=0.2, b=0.1, a=1.0))])
        self.scene_channel.log(SceneUpdate(entities=[entity]), log_time=time.time_ns())
        self.scene_updates += 1

    def close(self) -> dict[str, Any]:
        self.stop.set()
        self.wake.set()
        self.sender.join(timeout=2.0)
        self.server.stop()
        for sub in self.subs:
            self.node.destroy_subscription(sub)
        stats = {'forwarded': self.counts, 'tf_sets': self.tf_sets, 'scene_updates': self.scene_updates,
                 'dropped': self.dropped, 'tip_frame': self.tip}
        if self.stats_file:
            Path(self.stats_file).write_text(json.dumps(stats, indent=1))
        return stats


def _environment(domain_id: int | None, allow_network: bool) -> None:
    """This process's DDS settings, as the runner gives its nodes: loopback unless allowed."""
    dom = domain_id if domain_id is not None else os.environ.get('ROS_DOMAIN_ID', '').strip()
    if dom in ('', None):
        raise ValueError('no domain: give --domain-id N or set ROS_DOMAIN_ID '
                         "(the runner's first line names its domain)")
    env = ros_env.ros_environment(int(dom), allow_network=allow_network)
    ros_env.use_environment(env)
    for var in ('ROS_DOMAIN_ID', ros_env.ALLOW_NETWORK_VAR):
        if var in env:
            os.environ[var] = env[var]
        else:
            os.environ.pop(var, None)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='robot-control view', description=__doc__.splitlines()[0])
    p.add_argument('--domain-id', type=int, help='the stack\'s ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID)')
    p.add_argument('--namespace', default='/', help='the stack\'s namespace (default /)')
    p.add_argument('--port', type=int, default=DEFAULT_PORT,
                   help=f'WebSocket port (default {DEFAULT_PORT}; 0: any free port)')
    p.add_argument('--allow-network', action='store_true',
                   help='discover and serve beyond this host (default: loopback only)')
    p.add_argument('--duration', type=float, metavar='S', help='stop after S wall seconds')
    p.add_argument('--stats-file', default='', metavar='F', help='write the counts as JSON at the end')
    return p


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    if not 0 <= a.port <= 65535:
        print(f'robot-control view: --port {a.port}: not a port (0-65535)', file=sys.stderr)
        return 2
    if a.duration is not None and not a.duration > 0:
        print(f'robot-control view: --duration {a.duration:g}: must be > 0', file=sys.stderr)
        return 2
    try:
        _environment(a.domain_id, a.allow_network)
    except ValueError as exc:
        print(f'robot-control view: {exc}', file=sys.stderr)
        return 2
    if a.allow_network:
        print(ros_env.network_warning(), file=sys.stderr)
    import rclpy
    from rclpy.exceptions import InvalidNamespaceException
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.validate_namespace import validate_namespace
    namespace = a.namespace if a.namespace.startswith('/') else '/' + a.namespace   # as -r __ns:= needs
    try:
        validate_namespace(namespace)
    except InvalidNamespaceException as exc:
        print(f'robot-control view: --namespace {a.namespace!r}: {capped(str(exc).splitlines()[0])}',
              file=sys.stderr)
        return 2
    rclpy.init(args=['--ros-args', '-r', f'__ns:={namespace}'])
    node = rclpy.create_node('foxglove_view', start_parameter_services=False)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    view = None
    try:
        try:
            view = View(node, '0.0.0.0' if a.allow_network else '127.0.0.1', a.port, a.stats_file)
        except RuntimeError as exc:   # e.g. the port is taken
            print(f'robot-control view: cannot serve on port {a.port}: {exc}', file=sys.stderr)
            return 2
        print(f'robot-control view: serving {node.get_namespace()} of domain {os.environ["ROS_DOMAIN_ID"]} '
              f'at ws://127.0.0.1:{view.server.port} (open it in Foxglove: Open connection, '
              f'Foxglove WebSocket; layout docs/foxglove_layout.json)', flush=True)
        end = None if a.duration is None else time.monotonic() + a.duration
        while end is None or time.monotonic() < end:
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if view is not None:
            stats = view.close()
            print(f'robot-control view: {stats["forwarded"].get(view.state_topic, 0)} states, '
                  f'{stats["tf_sets"]} transform sets forwarded; {stats["dropped"]} dropped', flush=True)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())

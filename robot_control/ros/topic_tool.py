"""``robot-control topic``: inspect topics like ``ros2 topic``, built on rclpy's graph API.

    robot-control topic list [-t] [--spin-time S]
    robot-control topic echo TOPIC [--once] [--count N] [--field PATH] [--timeout S] [--flow-style]
    robot-control topic hz TOPIC [--window N] [--duration S]
    robot-control topic info TOPIC [--verbose]

``main(argv)`` takes the arguments after ``topic`` and returns the exit code.  Errors (unknown
topic, nothing received in time, bad environment) are one line on stderr and exit code 1.

The user's shell must name a private domain on loopback (``ROS_DOMAIN_ID`` 1..232 and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``); the tool refuses to run on the default domain 0.
The shipped Fast DDS profile is used unless ``FASTRTPS_DEFAULT_PROFILES_FILE`` is already set.
"""
from __future__ import annotations

import argparse
import array
import importlib
import math
import os
import re
import statistics
import sys
import time
from collections import deque
from itertools import pairwise
from typing import Any

from robot_control.ros import env as ros_env

PROG = 'robot-control topic'
DEFAULT_DISCOVERY_TIMEOUT = 5.0


class ToolError(Exception):
    """A user-facing failure: printed as one line on stderr, exit code 1."""


# ---------------------------------------------------------------------------------------------
# Message helpers (no rclpy needed)
# ---------------------------------------------------------------------------------------------

def import_message_type(type_name: str):
    """``pkg/msg/Type`` (or ``pkg/Type``) -> the Python message class."""
    parts = type_name.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or not all(parts):
        raise ToolError(f'not a message type name: {type_name!r}')
    pkg, kind, name = parts
    try:
        return getattr(importlib.import_module(f'{pkg}.{kind}'), name)
    except (ImportError, AttributeError):
        raise ToolError(f'message type {type_name} is not installed in this environment') from None


def message_to_dict(msg: Any) -> Any:
    """Recursively turn a ROS message (or field value) into plain dicts/lists/scalars."""
    if hasattr(msg, 'get_fields_and_field_types'):
        return {name: message_to_dict(getattr(msg, name))
                for name in msg.get_fields_and_field_types()}
    if isinstance(msg, (bytes, bytearray)):
        return list(msg)
    if isinstance(msg, array.array) or type(msg).__module__ == 'numpy':
        return message_to_dict(msg.tolist())
    if isinstance(msg, (list, tuple)):
        return [message_to_dict(v) for v in msg]
    return msg


_FIELD_TOKEN = re.compile(r'([A-Za-z_][A-Za-z0-9_]*)|\[(-?\d+)\]')


def extract_field(value: Any, path: str, check_only: bool = False) -> Any:
    """``pose.position.x`` / ``position[0]`` applied to a message.

    ``check_only``: validate the field names against a default-constructed message, stopping at
    the first index into an (empty) sequence.
    """
    for part in path.strip().split('.'):
        tokens = list(_FIELD_TOKEN.finditer(part))
        if (not part or not tokens or tokens[0].group(1) is None
                or ''.join(t.group(0) for t in tokens) != part):
            raise ToolError(f'bad field path {path!r}')
        for tok in tokens:
            name, index = tok.group(1), tok.group(2)
            if name is not None:
                fields = (value.get_fields_and_field_types()
                          if hasattr(value, 'get_fields_and_field_types') else None)
                if fields is None or name not in fields:
                    have = ', '.join(fields) if fields else 'none, it is not a message'
                    raise ToolError(f"no field '{name}' for {path!r} (fields: {have})")
                value = getattr(value, name)
            else:
                if check_only and not hasattr(value, 'get_fields_and_field_types'):
                    return None
                try:
                    value = value[int(index)]
                except (IndexError, TypeError, KeyError):
                    raise ToolError(f'index [{index}] out of range for {path!r}') from None
    return value


def to_yaml(value: Any, flow_style: bool = False) -> str:
    import yaml
    plain = message_to_dict(value)
    text = yaml.safe_dump(plain, default_flow_style=None if flow_style else False,
                          sort_keys=False, width=2 ** 31, allow_unicode=True)
    if text.endswith('\n...\n'):  # scalars get a document end marker
        text = text[:-4]
    return text.rstrip('\n')


def period_stats(stamps: list[float] | deque) -> dict[str, float] | None:
    """Rate and jitter from receive times (seconds): None with fewer than 2 stamps."""
    if len(stamps) < 2:
        return None
    seq = list(stamps)
    periods = [b - a for a, b in pairwise(seq)]
    mean = statistics.fmean(periods)
    return {'rate': 1.0 / mean if mean > 0 else math.inf, 'mean': mean, 'min': min(periods),
            'max': max(periods), 'std': statistics.pstdev(periods), 'window': len(seq)}


def format_hz(stats: dict[str, float]) -> str:
    return (f"average rate: {stats['rate']:.3f}\n"
            f"\tmin: {stats['min']:.6f}s max: {stats['max']:.6f}s "
            f"std dev: {stats['std']:.6f}s window: {stats['window']}")


# ---------------------------------------------------------------------------------------------
# rclpy side
# ---------------------------------------------------------------------------------------------

class ToolSession:
    """A private rclpy context + node + SingleThreadedExecutor, torn down on exit."""

    def __init__(self, tool: str = 'topic_tool', enable_rosout: bool = False) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        self.rclpy = rclpy
        self.context = rclpy.Context()
        from robot_control.ros.env import use_profile_by_default
        use_profile_by_default()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(
            f'robot_control_{tool}_{os.getpid()}', context=self.context,
            start_parameter_services=False, enable_rosout=enable_rosout)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            self.executor.spin_once(timeout_sec=min(left, 0.05))

    def close(self) -> None:
        try:
            self.executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
        finally:
            self.context.try_shutdown()

    def topic_types(self) -> dict[str, list[str]]:
        return dict(self.node.get_topic_names_and_types())

    def wait_for_topic(self, topic: str, timeout: float, need_publisher: bool) -> list[str]:
        """Spin until ``topic`` is in the graph (with a publisher if asked); its types."""
        end = time.monotonic() + timeout
        while True:
            types = self.topic_types().get(topic)
            if types and (not need_publisher or self.node.get_publishers_info_by_topic(topic)):
                return types
            if time.monotonic() >= end:
                if types:
                    raise ToolError(f'topic {topic} has no publisher (waited {timeout:g} s)')
                raise ToolError(f'unknown topic {topic} (not seen in the ROS graph within '
                                f'{timeout:g} s on ROS_DOMAIN_ID={os.environ.get("ROS_DOMAIN_ID")})')
            self.executor.spin_once(timeout_sec=0.05)

    def subscription_qos(self, topic: str):
        """A QoS that matches every current publisher of ``topic`` (like ros2cli does)."""
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        pubs = self.node.get_publishers_info_by_topic(topic)
        qos = QoSProfile(depth=10)
        reliabilities = {p.qos_profile.reliability for p in pubs}
        durabilities = {p.qos_profile.durability for p in pubs}
        qos.reliability = (ReliabilityPolicy.RELIABLE
                           if pubs and reliabilities == {ReliabilityPolicy.RELIABLE}
                           else ReliabilityPolicy.BEST_EFFORT)
        qos.durability = (DurabilityPolicy.TRANSIENT_LOCAL
                          if pubs and durabilities == {DurabilityPolicy.TRANSIENT_LOCAL}
                          else DurabilityPolicy.VOLATILE)
        return qos


def _resolve(topic: str) -> str:
    topic = topic.strip()
    if not topic:
        raise ToolError('empty topic name')
    if topic.startswith('~'):
        raise ToolError(f'private topic names are not supported: {topic}')
    return topic if topic.startswith('/') else '/' + topic


def _single_type(topic: str, types: list[str]) -> str:
    if len(types) != 1:
        raise ToolError(f'topic {topic} has several types ({", ".join(types)}); cannot subscribe')
    return types[0]


def _out(text: str) -> None:
    sys.stdout.write(text + '\n')
    sys.stdout.flush()


#: The tool's own node makes these; a graph with only them has not been discovered yet.
OWN_TOPICS = {'/rosout', '/parameter_events'}
#: After the spin time, list once the graph has not changed for this long.
LIST_SETTLE_S = 0.5
#: ... but wait no longer than this for a graph that is still growing or empty.
LIST_MAX_WAIT_S = 6.0


def cmd_list(s: ToolSession, args) -> int:
    # discovery is not instant on a loaded machine (seen: 1 of 20 lists empty at load 14 after
    # a fixed 1.5 s), so go on while the graph still grows or shows only our own topics
    start = time.monotonic()
    s.spin_for(args.spin_time)
    seen, changed = set(s.topic_types()), time.monotonic()
    while time.monotonic() - start < max(args.spin_time, LIST_MAX_WAIT_S):
        if seen - OWN_TOPICS and time.monotonic() - changed >= LIST_SETTLE_S:
            break
        s.spin_for(0.1)
        now = set(s.topic_types())
        if now != seen:
            seen, changed = now, time.monotonic()
    for name, types in sorted(s.topic_types().items()):
        _out(f"{name} [{', '.join(types)}]" if args.show_types else name)
    return 0


def cmd_info(s: ToolSession, args) -> int:
    topic = _resolve(args.topic)
    types = s.wait_for_topic(topic, args.discovery_timeout, need_publisher=False)
    s.spin_for(args.settle)  # let the remaining endpoints of the topic arrive
    types = s.topic_types().get(topic, types)
    pubs = s.node.get_publishers_info_by_topic(topic)
    subs = s.node.get_subscriptions_info_by_topic(topic)
    blocks = [f"Type: {', '.join(types)}"]
    for label, endpoints in (('Publisher', pubs), ('Subscription', subs)):
        blocks.append(f'{label} count: {len(endpoints)}')
        if args.verbose:
            blocks += [str(e) for e in endpoints]
    _out(('\n\n' if args.verbose else '\n').join(blocks))
    return 0


def cmd_echo(s: ToolSession, args) -> int:
    topic = _resolve(args.topic)
    type_name = _single_type(topic, s.wait_for_topic(topic, args.discovery_timeout, True))
    msg_type = import_message_type(type_name)
    if args.field:  # fail on a bad path now rather than at the first message
        extract_field(msg_type(), args.field, check_only=True)
    wanted = 1 if args.once else args.count
    received = 0

    def on_msg(msg) -> None:
        nonlocal received
        if wanted and received >= wanted:
            return
        value = extract_field(msg, args.field) if args.field else msg
        _out(to_yaml(value, args.flow_style) + '\n---')
        received += 1

    s.node.create_subscription(msg_type, topic, on_msg, s.subscription_qos(topic))
    end = time.monotonic() + args.timeout if args.timeout else math.inf
    while not wanted or received < wanted:
        if time.monotonic() >= end:
            raise ToolError(f'received {received} of {wanted or "any"} message(s) on {topic} '
                            f'within {args.timeout:g} s')
        s.executor.spin_once(timeout_sec=0.1)
    return 0


def cmd_hz(s: ToolSession, args) -> int:
    topic = _resolve(args.topic)
    type_name = _single_type(topic, s.wait_for_topic(topic, args.discovery_timeout, True))
    msg_type = import_message_type(type_name)
    stamps: deque = deque(maxlen=args.window)
    # raw=True: we only need arrival times, so skip deserialisation
    s.node.create_subscription(msg_type, topic, lambda _b: stamps.append(time.monotonic()),
                               s.subscription_qos(topic), raw=True)
    start = time.monotonic()
    end = start + args.duration if args.duration else math.inf
    next_report = start + 1.0
    last = None
    try:
        while (now := time.monotonic()) < end:
            s.executor.spin_once(timeout_sec=min(0.05, max(0.0, end - now)))
            if time.monotonic() >= next_report:
                next_report += 1.0
                stats = period_stats(stamps)
                if stats is not None and len(stamps) != last:
                    last = len(stamps)
                    _out(format_hz(stats))
    except KeyboardInterrupt:
        return 0
    stats = period_stats(stamps)
    if stats is None:
        raise ToolError(f'fewer than 2 messages on {topic} in {args.duration:g} s')
    _out(format_hz(stats))
    return 0


# ---------------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------------

class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit code 1 (argparse's default is 2 + usage)
        raise ToolError(message)


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f'must be >= 1, got {value}')
    return value


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f'must be > 0, got {text}')
    return value


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog=PROG, description='Inspect ROS 2 topics on this ROS_DOMAIN_ID (loopback).')
    sub = p.add_subparsers(dest='command', required=True, parser_class=_Parser)

    def common(sp: argparse.ArgumentParser) -> None:
        sp.add_argument('--discovery-timeout', type=_positive_float,
                        default=DEFAULT_DISCOVERY_TIMEOUT, metavar='S',
                        help=f'how long to wait for the topic to appear '
                             f'(default {DEFAULT_DISCOVERY_TIMEOUT:g} s)')

    sp = sub.add_parser('list', help='list the topics in the graph')
    sp.add_argument('-t', '--show-types', action='store_true', help='also print the types')
    sp.add_argument('--spin-time', type=_positive_float, default=1.5, metavar='S',
                    help='discovery time before listing (default 1.5 s; longer while the graph still grows)')

    sp = sub.add_parser('echo', help='print the messages of a topic as YAML')
    sp.add_argument('topic')
    sp.add_argument('--once', action='store_true', help='print one message and exit')
    sp.add_argument('--count', type=_positive_int, metavar='N', help='exit after N messages')
    sp.add_argument('--field', metavar='PATH', help='print only this field (a.b[0].c)')
    sp.add_argument('--timeout', type=_positive_float, metavar='S',
                    help='fail if the messages asked for have not arrived after S seconds')
    sp.add_argument('--flow-style', action='store_true', help='print arrays inline')
    common(sp)

    sp = sub.add_parser('hz', help='print the rate of a topic and its jitter')
    sp.add_argument('topic')
    sp.add_argument('--window', type=_positive_int, default=10000, metavar='N',
                    help='number of messages the statistics use (default 10000)')
    sp.add_argument('--duration', type=_positive_float, metavar='S',
                    help='measure for S seconds, print the result and exit')
    common(sp)

    sp = sub.add_parser('info', help='type, publishers and subscriptions of a topic')
    sp.add_argument('topic')
    sp.add_argument('-v', '--verbose', action='store_true',
                    help='list every endpoint with node, GID and QoS')
    sp.add_argument('--settle', type=float, default=0.5, help=argparse.SUPPRESS)
    common(sp)
    return p


def _prepare_environment() -> None:
    problems = ros_env.check_loopback()
    if problems:
        raise ToolError(
            '; '.join(problems) + '. Set a private domain on loopback first, e.g. '
            '`export ROS_DOMAIN_ID=57 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST` '
            '(the same ROS_DOMAIN_ID as the nodes to inspect)')
    os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    if not os.environ.get('FASTRTPS_DEFAULT_PROFILES_FILE'):
        try:
            os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(ros_env.profile_path())
        except FileNotFoundError:
            pass


COMMANDS = {'list': cmd_list, 'echo': cmd_echo, 'hz': cmd_hz, 'info': cmd_info}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    session = None
    try:
        try:
            args = build_parser().parse_args(argv)
        except SystemExit as exc:  # --help
            return int(exc.code or 0)
        _prepare_environment()
        session = ToolSession()
        return COMMANDS[args.command](session, args)
    except ToolError as exc:
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 0
    except BrokenPipeError:  # e.g. `... echo /x | head -3`
        try:
            sys.stdout = open(os.devnull, 'w')
        except OSError:
            pass
        return 0
    except Exception as exc:  # never a traceback for the user
        name = type(exc).__name__
        if name == 'ExternalShutdownException':  # rclpy: SIGINT/SIGTERM during spin
            return 0
        print(f'{PROG}: error: {name}: {exc}', file=sys.stderr)
        return 1
    finally:
        if session is not None:
            try:
                session.close()
            except Exception:
                pass


if __name__ == '__main__':
    sys.exit(main())

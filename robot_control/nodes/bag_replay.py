"""bag_replay: republishes a rosbag2 MCAP bag's messages on their topics, with their timing.

Messages are published raw (the recorded CDR bytes) in log-time order; message k goes out at
``wall_start + (log_time_k - t_begin) / rate``, with ``t_begin`` the bag's start plus
``start_offset``. Works on any rosbag2 MCAP bag with CDR messages of installed types,
including bags whose recorder was killed (read by scanning; the chunk being written is lost).

Parameters (``--ros-args -p name:=value``; ``robot-control bag play BAG --flags`` sets them):
``bag_path`` (required), ``rate``, ``start_offset``, ``duration``, ``loop``, ``delay``,
``topics``, ``remap``, ``clock``, ``wait_for_subscribers`` / ``wait_timeout``, ``stats_file``.
Each publisher offers the recorded QoS, with unknown history as keep-last 100 (1000 for
transient-local topics); at the end reliable publishers wait (at most 5 s) for their
acknowledgements. Exit codes: 0 done, 1 no subscribers in time, 2 invalid parameter or
unusable bag. See docs/bags.md.
"""
from __future__ import annotations

import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from robot_control.bag import BagError, BagReader, QosProfile, TopicInfo
from robot_control.core.stats import StreamingStats
from robot_control.core.validation import ConfigError
from robot_control.ros import messages
from robot_control.ros.messages import ns_stamp
from robot_control.ros.names import CLOCK_QOS, PUBLISHER_DEPTH
from robot_control.ros.node_params import declare, str_list
from robot_control.ros.spin import percentiles, run, unacknowledged, write_stats

__all__ = ['ReplayOptions', 'ReplayTopic', 'ReplayPlan', 'plan_replay', 'replay_qos', 'message_class',
           'BagReplay', 'main']

CLOCK_TOPIC = '/clock'
DEFAULT_DEPTH = PUBLISHER_DEPTH
LATCHED_DEPTH = 1000
ACK_TIMEOUT_S = 5.0
#: After the subscriber counts are reached, let the other side's matching settle too.
MATCH_SETTLE_S = 0.2


@dataclass
class ReplayOptions:
    """What to play; the node's parameters, or ``robot-control bag play``'s flags."""

    bag_path: str
    rate: float = 1.0
    start_offset: float = 0.0
    duration: float = 0.0
    loop: bool = False
    delay: float = 0.0
    topics: list[str] = field(default_factory=list)
    remap: dict[str, str] = field(default_factory=dict)
    clock: bool = False
    wait_for_subscribers: int = 0
    wait_timeout: float = 30.0
    stats_file: str = ''

    def check(self) -> None:
        if not self.bag_path:
            raise ConfigError('bag_path: missing (the bag to play)')
        if not self.rate > 0:
            raise ConfigError(f'rate: must be > 0, got {self.rate}')
        if self.start_offset < 0:
            raise ConfigError(f'start_offset: must be >= 0 s, got {self.start_offset}')
        if self.duration < 0:
            raise ConfigError(f'duration: must be >= 0 s (0: to the end), got {self.duration}')
        if self.delay < 0:
            raise ConfigError(f'delay: must be >= 0 s, got {self.delay}')
        if self.wait_for_subscribers < 0:
            raise ConfigError(f'wait_for_subscribers: must be >= 0, got {self.wait_for_subscribers}')
        if not self.wait_timeout > 0:
            raise ConfigError(f'wait_timeout: must be > 0 s, got {self.wait_timeout}')


@dataclass
class ReplayTopic:
    """One played topic: bag name, published name, type, message class and QoS."""

    topic: str
    out: str
    type: str
    msg_class: Any
    qos: QoSProfile
    count: int


@dataclass
class ReplayPlan:
    topics: dict[str, ReplayTopic]
    start_ns: int
    end_ns: int
    begin_ns: int         # first log time played (bag start + offset)
    stop_ns: int | None   # last log time played (None: to the end)
    warnings: list[str]

    @property
    def messages(self) -> int:
        return sum(t.count for t in self.topics.values())


def parse_remaps(entries: Iterable[str]) -> dict[str, str]:
    """``['old:=new', ...]`` -> {old: new}; ConfigError on a malformed entry."""
    out: dict[str, str] = {}
    for entry in entries:
        old, sep, new = str(entry).partition(':=')
        old, new = old.strip(), new.strip()
        if not sep or not old or not new:
            raise ConfigError(f"remap: expected 'old:=new', got {entry!r}")
        if old in out:
            raise ConfigError(f'remap: {old} remapped twice')
        out[old] = new
    return out


def message_class(type_name: str) -> Any:
    """The Python message class of ``pkg/msg/Type``; ConfigError if it is not installed."""
    return messages.message_class(
        type_name, hint='install its interface package or leave the topic out with --topics')


def replay_qos(info: TopicInfo) -> QoSProfile:
    """The QoS to offer for a topic, from its recorded offers (see the module docstring)."""
    offers: Sequence[QosProfile] = info.qos
    if not offers:
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=DEFAULT_DEPTH,
                          reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
    reliable = all(q.reliability in ('reliable', 'system_default', 'unknown',
                                     'best_available') for q in offers)
    latched = all(q.durability == 'transient_local' for q in offers)
    first = offers[0]
    if first.history == 'keep_all' and all(q.history == 'keep_all' for q in offers):
        history, depth = HistoryPolicy.KEEP_ALL, max(first.depth, 1)
    else:
        depths = [q.depth for q in offers if q.history == 'keep_last' and q.depth > 0]
        history = HistoryPolicy.KEEP_LAST
        depth = max(depths) if depths else (LATCHED_DEPTH if latched else DEFAULT_DEPTH)
    return QoSProfile(history=history, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def plan_replay(opts: ReplayOptions, bag: BagReader | None = None) -> ReplayPlan:
    """Check ``opts`` against the bag and resolve what to publish; ConfigError or BagError."""
    opts.check()
    own = bag is None
    reader = BagReader(opts.bag_path) if bag is None else bag
    try:
        topics = reader.topics
        if not topics or reader.message_count == 0:
            raise ConfigError(f'bag_path: {opts.bag_path} holds no messages')
        unknown = [t for t in opts.topics if t not in topics]
        if unknown:
            raise ConfigError(f'topics: {", ".join(unknown)} not in the bag (it has {", ".join(topics)})')
        wanted = list(dict.fromkeys(opts.topics)) or list(topics)
        if opts.clock:
            wanted = [t for t in wanted if t != CLOCK_TOPIC]
        bad_remaps = [old for old in opts.remap if old not in wanted]
        if bad_remaps:
            raise ConfigError(f'remap: {", ".join(bad_remaps)} not among the played topics '
                              f'({", ".join(wanted)})')
        outs = [opts.remap.get(t, t) for t in wanted]
        if opts.clock:
            outs.append(CLOCK_TOPIC)
        dupes = sorted({o for o in outs if outs.count(o) > 1})
        if dupes:
            raise ConfigError(f'remap: several topics would be published on {", ".join(dupes)}')
        plan: dict[str, ReplayTopic] = {}
        skipped: list[str] = []
        for name in wanted:
            info = topics[name]
            if info.serialization_format and info.serialization_format != 'cdr':
                raise ConfigError(f'topic {name}: serialization format {info.serialization_format!r} '
                                  'is not supported (only cdr)')
            if not info.type:
                raise ConfigError(f'topic {name}: the bag has no message type for it (missing schema)')
            try:
                cls = message_class(info.type)
            except ConfigError as exc:
                if opts.topics:   # asked for by name: refused
                    raise ConfigError(f'topic {name}: {exc}') from None
                # e.g. /tf: tf2_msgs has no wheel for rclpy; the bag keeps it for Foxglove and rosbags
                skipped.append(f'topic {name} not played: its type {info.type} is not installed for '
                               'rclpy here (it stays in the bag for Foxglove and rosbags)')
                continue
            plan[name] = ReplayTopic(name, opts.remap.get(name, name), info.type, cls,
                                     replay_qos(info), info.count)
        start, end = reader.start_time_ns, reader.end_time_ns
        assert start is not None and end is not None
        begin = start + int(round(opts.start_offset * 1e9))
        if begin > end:
            raise ConfigError(f'start_offset: {opts.start_offset} s is past the end of the bag '
                              f'({(end - start) / 1e9:.3f} s long)')
        stop = begin + int(round(opts.duration * 1e9)) if opts.duration > 0 else None
        if not plan:
            raise ConfigError(f'bag_path: none of its topics can be played here ({"; ".join(skipped)})')
        return ReplayPlan(plan, start, end, begin, stop, list(reader.warnings) + skipped)
    finally:
        if own:
            reader.close()


def _number(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f'{name}: expected a number, got {value!r}')
    return float(value)


def options_from_params(values: Mapping[str, Any]) -> ReplayOptions:
    """ReplayOptions from the node's (flat) parameter values."""
    def get(name: str, default: Any) -> Any:
        return values.get(name, default)

    loop, clock = get('loop', False), get('clock', False)
    if not isinstance(loop, bool) or not isinstance(clock, bool):
        raise ConfigError(f'loop/clock: expected true or false, got {loop!r}/{clock!r}')
    wait = get('wait_for_subscribers', 0)
    if isinstance(wait, bool) or not isinstance(wait, int):
        raise ConfigError(f'wait_for_subscribers: expected an integer, got {wait!r}')
    bag_path, stats = get('bag_path', ''), get('stats_file', '')
    if not isinstance(bag_path, str) or not isinstance(stats, str):
        raise ConfigError('bag_path and stats_file must be strings')
    opts = ReplayOptions(
        bag_path=bag_path, rate=_number(get('rate', 1.0), 'rate'),
        start_offset=_number(get('start_offset', 0.0), 'start_offset'),
        duration=_number(get('duration', 0.0), 'duration'), loop=loop,
        delay=_number(get('delay', 0.0), 'delay'),
        topics=str_list(get('topics', ''), 'topics'),
        remap=parse_remaps(str_list(get('remap', ''), 'remap')), clock=clock,
        wait_for_subscribers=wait, wait_timeout=_number(get('wait_timeout', 30.0), 'wait_timeout'),
        stats_file=stats)
    opts.check()
    return opts


class BagReplay:
    def __init__(self, node: Node) -> None:
        self.node = node
        declare(node, 'bag_path', '', 'Bag directory or .mcap file to play')
        declare(node, 'rate', 1.0, 'Playback speed factor (2.0: twice as fast)')
        declare(node, 'start_offset', 0.0, 'Skip this much bag time (s) from the start')
        declare(node, 'duration', 0.0, 'Play only this much bag time (s) from the offset; 0: to the end')
        declare(node, 'loop', False, 'Start over at the end, until stopped')
        declare(node, 'topics', '', 'Topics to play (list or comma-separated; empty: all)')
        declare(node, 'remap', '', "Remappings 'old:=new' (list or comma-separated)")
        declare(node, 'delay', 0.0, 'Wait this long (s, wall) before playing, after the subscribers matched')
        declare(node, 'clock', False, 'Publish /clock from the log times (and skip a recorded /clock)')
        declare(node, 'wait_for_subscribers', 0, 'Wait until every played topic has this many subscribers')
        declare(node, 'wait_timeout', 30.0, 'Give up waiting for subscribers after this long (s, wall)')
        declare(node, 'stats_file', '', 'Write counts and timing here (JSON) on exit')
        values = {name: p.value for name, p in node.get_parameters_by_prefix('').items()}
        self.opts = options_from_params(values)
        try:
            self.bag = BagReader(self.opts.bag_path)
        except BagError as exc:
            raise ConfigError(f'bag_path: {exc}') from None
        try:
            self.plan = plan_replay(self.opts, self.bag)
        except BagError as exc:
            self.bag.close()
            raise ConfigError(f'bag_path: {exc}') from None
        except BaseException:
            self.bag.close()
            raise
        log = node.get_logger()
        for w in self.plan.warnings:
            log.warning(w)
        self.pubs: dict[str, Any] = {}
        for name, t in self.plan.topics.items():
            try:
                self.pubs[name] = node.create_publisher(t.msg_class, t.out, t.qos)
            except Exception as exc:  # invalid remapped name, type support missing, ...
                self.bag.close()
                raise ConfigError(f'topic {name} -> {t.out}: cannot create the publisher ({exc})') from None
        self.clock_pub = None
        if self.opts.clock:
            from rosgraph_msgs.msg import Clock
            self.clock_cls = Clock
            self.clock_pub = node.create_publisher(Clock, CLOCK_TOPIC, CLOCK_QOS)
        self.counts = {name: 0 for name in self.plan.topics}
        self.clock_count = 0
        self.lateness_us = StreamingStats()  # bounded: a looping replay runs for as long as it is let
        self.loops = 0
        self.wall_s = 0.0
        self.first_publish: float | None = None
        self.last_publish: float | None = None
        self.completed = False
        log.info(f'playing {self.plan.messages} messages of {", ".join(self.plan.topics)} from '
                 f'{self.opts.bag_path} at rate {self.opts.rate:g}'
                 + (f', offset {self.opts.start_offset:g} s' if self.opts.start_offset else '')
                 + (f', {self.opts.duration:g} s' if self.opts.duration else '')
                 + (', looping' if self.opts.loop else '') + (', with /clock' if self.clock_pub else ''))

    # -- waiting -----------------------------------------------------------------------
    def _ok(self) -> bool:
        return self.node.context.ok()

    def _sleep_until(self, target_ns: int) -> None:
        while True:
            left = target_ns - time.monotonic_ns()
            if left <= 0:
                return
            if not self._ok():
                raise ExternalShutdownException()
            time.sleep(min(left / 1e9, 0.05))

    def wait_for_subscribers(self) -> bool:
        need = self.opts.wait_for_subscribers
        if need <= 0:
            return True
        watched = {t.out: self.pubs[name] for name, t in self.plan.topics.items() if t.count > 0}
        if self.clock_pub is not None:
            watched[CLOCK_TOPIC] = self.clock_pub
        deadline = time.monotonic() + self.opts.wait_timeout
        while True:
            missing = [out for out, p in watched.items() if p.get_subscription_count() < need]
            if not missing:
                break
            if time.monotonic() > deadline:
                self.node.get_logger().error(
                    f'no {need} subscriber(s) within {self.opts.wait_timeout:g} s on {", ".join(missing)}; '
                    'nothing played')
                return False
            if not self._ok():
                raise ExternalShutdownException()
            time.sleep(0.01)
        time.sleep(MATCH_SETTLE_S)
        return True

    # -- playing -----------------------------------------------------------------------
    def play_once(self) -> int:
        plan, rate = self.plan, self.opts.rate
        wall0 = time.monotonic_ns()
        sent = 0
        last_clock = None
        for m in self.bag.messages(list(plan.topics)):
            if m.log_time_ns < plan.begin_ns:
                continue
            if plan.stop_ns is not None and m.log_time_ns > plan.stop_ns:
                break
            target = wall0 + int((m.log_time_ns - plan.begin_ns) / rate)
            self._sleep_until(target)
            if not self._ok():
                raise ExternalShutdownException()
            if self.clock_pub is not None and m.log_time_ns != last_clock:
                self.clock_pub.publish(self.clock_cls(clock=ns_stamp(m.log_time_ns)))
                self.clock_count += 1
                last_clock = m.log_time_ns
            self.pubs[m.topic].publish(m.data)
            now = time.monotonic_ns()
            self.lateness_us.add((now - target) / 1e3)
            self.counts[m.topic] += 1
            self.first_publish = now / 1e9 if self.first_publish is None else self.first_publish
            self.last_publish = now / 1e9
            sent += 1
        return sent

    def spin(self, executor: SingleThreadedExecutor) -> int:
        if not self.wait_for_subscribers():
            return 1
        if self.opts.delay > 0:
            self._sleep_until(time.monotonic_ns() + int(self.opts.delay * 1e9))
        t0 = time.monotonic()
        try:
            while True:
                sent = self.play_once()
                self.loops += 1
                if not self.opts.loop or sent == 0:
                    break
                executor.spin_once(timeout_sec=0.0)
            self._wait_acked()
            self.completed = True
        finally:
            self.wall_s = time.monotonic() - t0
        self.node.get_logger().info(f'done: {sum(self.counts.values())} messages in {self.wall_s:.3f} s')
        return 0

    def _wait_acked(self) -> None:
        pubs = list(self.pubs.values()) + ([self.clock_pub] if self.clock_pub is not None else [])
        for topic in unacknowledged(pubs, ACK_TIMEOUT_S):
            self.node.get_logger().warning(f'{topic}: not every message was acknowledged within '
                                           f'{ACK_TIMEOUT_S:g} s')

    def close(self) -> None:
        self.bag.close()
        write_stats(self.opts.stats_file, {
            'topics': {self.plan.topics[n].out: c for n, c in self.counts.items()},
            'messages': sum(self.counts.values()), 'clock': self.clock_count, 'loops': self.loops,
            'completed': self.completed, 'wall_s': self.wall_s,
            'first_publish_s': self.first_publish, 'last_publish_s': self.last_publish,
            'lateness_us': percentiles(self.lateness_us)})


def main(args: list[str] | None = None) -> int:
    return run('bag_replay', BagReplay, args)


if __name__ == '__main__':
    raise SystemExit(main())

"""``robot-control bag info|reindex|play BAG [options]``.

* ``info BAG [--json] [--quick]``: what ``ros2 bag info`` prints, after reading every chunk
  and checking its CRC; a bag with unreadable chunks exits 1, after the facts;
* ``reindex BAG [--no-keep-original] [--json]``: rebuild the MCAP summary and
  ``metadata.yaml`` of a bag whose writer died or that holds unreadable chunks;
* ``play BAG [options]``: run the ``bag_replay`` node (:mod:`robot_control.nodes.bag_replay`)
  as a child process, its flags (``robot-control bag play BAG --help``) turned into
  ``--ros-args -p`` parameters, on the caller's private loopback domain.

Bad input gives one line on stderr (at most 300 characters, :func:`_err`) and a non-zero exit
code, never a traceback (``ROBOT_CONTROL_DEBUG=1`` gives one for an unexpected error); a
hostile bag is refused with exit code 2 before any of its files is opened. See docs/bags.md
(robot-control bag) and docs/safety.md (hostile and damaged bags).
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import subprocess
import sys
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

__all__ = ['main', 'play_command']

EXIT_BAD_INPUT = 1
EXIT_USAGE = 2
EXIT_ENV = 3


class _UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    """argparse that raises instead of printing usage and exiting: errors stay one line."""

    def error(self, message: str) -> NoReturn:
        raise _UsageError(message)


def _err(verb: str, message: object) -> None:
    from robot_control.bag import one_line
    # One short line, whatever the exception holds (a hostile bag's values can be megabytes).
    print(f'robot-control bag {verb}: {one_line(message)}', file=sys.stderr)


def _json_default(value: Any) -> Any:
    return str(value)


# -- info ------------------------------------------------------------------------------------

def _info(bag: str, rest: Sequence[str]) -> int:
    p = _Parser(prog='robot-control bag info', description='ros2 bag info for a rosbag2 MCAP bag')
    p.add_argument('--json', action='store_true', help='print the facts as JSON')
    p.add_argument('--quick', action='store_true',
                   help="trust the summary: do not read every chunk to check its CRC")
    a = p.parse_args(list(rest))
    from robot_control.bag import bag_info, format_info
    from robot_control.bag.info import damage
    info = bag_info(bag, verify=not a.quick)
    if a.json:
        print(json.dumps(info, indent=1, default=_json_default))
    else:
        sys.stdout.write(format_info(info))
    if info['unreadable_chunks']:  # the facts are printed, but the bag is not whole
        _err('info', f'{bag}: {damage(info)}')
        return EXIT_BAD_INPUT
    return 0


# -- reindex ---------------------------------------------------------------------------------

def _reindex(bag: str, rest: Sequence[str]) -> int:
    p = _Parser(prog='robot-control bag reindex', description='repair a bag whose writer died')
    p.add_argument('--no-keep-original', action='store_true',
                   help='delete the unrepaired files (default: keep them as <name>.mcap.orig)')
    p.add_argument('--json', action='store_true')
    a = p.parse_args(list(rest))
    from robot_control.bag import reindex
    out = reindex(bag, keep_original=not a.no_keep_original)
    if a.json:
        print(json.dumps(out, indent=1, default=_json_default))
        return 0
    if out['rewritten']:
        for name, orig in zip(out['rewritten'], out['originals'] + [None] * len(out['rewritten']),
                              strict=False):  # padded: not every rewritten file kept an original
            kept = f' (original kept as {orig})' if orig else ''
            print(f'rebuilt the summary of {name}{kept}')
            lost = out['salvaged'].get(name)
            if lost:
                print(f"  salvaged: {lost['unreadable_chunks']} unreadable chunks dropped, "
                      f"{'at least ' if lost['lost_unknown'] else ''}{lost['lost_messages']} "
                      f"messages lost, {lost['kept']} kept")
    else:
        print('every file already had a valid summary; no file rewritten')
    if out.get('removed_reserve'):
        print('removed the disk-full reserve (.reserve) the recorder left')
    print(f"rebuilt {out['metadata']}: {out['message_count']} messages, "
          f"{out['duration_ns'] / 1e9:.3f} s, {len(out['topics'])} topics")
    for topic, count in out['topics'].items():
        print(f'  {topic}: {count}')
    from robot_control.bag import one_line
    for w in out['warnings']:
        print(f'warning: {one_line(w)}')
    return 0


# -- play ------------------------------------------------------------------------------------

def _play_parser() -> _Parser:
    p = _Parser(prog='robot-control bag play',
                description='republish a bag with its timing (bag_replay node)')
    p.add_argument('--rate', type=float, default=1.0, help='speed factor (default 1.0)')
    p.add_argument('--start-offset', type=float, default=0.0, metavar='S', help='skip S seconds of bag time')
    p.add_argument('--duration', type=float, default=0.0, metavar='S',
                   help='play S seconds of bag time from the offset (default: to the end)')
    p.add_argument('--loop', action='store_true', help='start over at the end, until stopped')
    p.add_argument('--delay', type=float, default=0.0, metavar='S',
                   help='wait S seconds (wall) before playing, after --wait-for-subscribers')
    p.add_argument('--topics', nargs='+', default=[], metavar='TOPIC', help='topics to play (default: all)')
    p.add_argument('--remap', nargs='+', default=[], metavar='OLD:=NEW', help='publish OLD on NEW')
    p.add_argument('--clock', action='store_true',
                   help='publish /clock from the log times (a recorded /clock is then not played)')
    p.add_argument('--wait-for-subscribers', type=int, default=0, metavar='N',
                   help='wait until every played topic has N subscribers (bounded by --wait-timeout)')
    p.add_argument('--wait-timeout', type=float, default=30.0, metavar='S')
    p.add_argument('--stats-file', default='', help='write counts and timing here (JSON) on exit')
    return p


def _yaml(value: Any) -> str:
    """A parameter value for ``-p name:=value`` (JSON is valid YAML: strings stay strings)."""
    return json.dumps(value)


def play_command(bag: str, rest: Sequence[str]) -> tuple[list[str], Any]:
    """(argv of the bag_replay child, its ReplayOptions), checked against the bag.

    Raises _UsageError for bad flags, ConfigError/BagError for a bag or option that cannot
    be played.
    """
    rest = list(rest)
    extra: list[str] = []
    if '--ros-args' in rest:
        i = rest.index('--ros-args')
        rest, extra = rest[:i], rest[i + 1:]
    a = _play_parser().parse_args(rest)
    from robot_control.nodes.bag_replay import ReplayOptions, parse_remaps, plan_replay
    path = str(Path(bag).resolve()) if Path(bag).exists() else bag
    opts = ReplayOptions(bag_path=path, rate=a.rate, start_offset=a.start_offset, duration=a.duration,
                         loop=a.loop, delay=a.delay, topics=list(a.topics), remap=parse_remaps(a.remap),
                         clock=a.clock, wait_for_subscribers=a.wait_for_subscribers,
                         wait_timeout=a.wait_timeout,
                         stats_file=a.stats_file)
    plan_replay(opts)  # fail here, in one line, rather than in the node
    params: dict[str, Any] = {'bag_path': opts.bag_path, 'rate': float(opts.rate),
                              'start_offset': float(opts.start_offset), 'duration': float(opts.duration),
                              'loop': opts.loop, 'delay': float(opts.delay), 'clock': opts.clock,
                              'wait_for_subscribers': int(opts.wait_for_subscribers),
                              'wait_timeout': float(opts.wait_timeout)}
    if opts.topics:
        params['topics'] = opts.topics
    if a.remap:
        params['remap'] = list(a.remap)
    if opts.stats_file:
        params['stats_file'] = str(Path(opts.stats_file).resolve())
    argv = [sys.executable, '-m', 'robot_control.nodes.bag_replay', '--ros-args']
    for name, value in params.items():
        argv += ['-p', f'{name}:={_yaml(value)}']
    return argv + extra, opts


def _play(bag: str, rest: Sequence[str]) -> int:
    # The caller's environment must already be loopback-only on a non-zero domain; the child
    # gets the project's full DDS environment for that domain.
    from robot_control.ros import env as ros_env
    problems = ros_env.check_loopback()
    if problems:
        _err('play', 'DDS must stay on loopback on a private domain: ' + '; '.join(problems) +
             '. Set e.g. `export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=57` '
             '(an id in 1..101 that no other run uses); domain 0 is never used.')
        return EXIT_ENV
    argv, _ = play_command(bag, rest)
    env = ros_env.ros_environment(int(os.environ['ROS_DOMAIN_ID']))
    proc = subprocess.Popen(argv, env=env, stdin=subprocess.DEVNULL)

    def forward(signum: int, _frame: Any) -> None:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)

    old_term = signal.signal(signal.SIGTERM, forward)
    try:
        while True:
            try:
                code = proc.wait()
                break
            except KeyboardInterrupt:
                forward(signal.SIGINT, None)  # a terminal's Ctrl-C reached the child already
        return 0 if code in (-signal.SIGINT, 130) else (code if code >= 0 else 128 - code)
    finally:
        signal.signal(signal.SIGTERM, old_term)
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(5.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


# -- entry -----------------------------------------------------------------------------------

_VERBS = {'info': _info, 'reindex': _reindex, 'play': _play}


def main(args: argparse.Namespace) -> int:
    """Run ``robot-control bag VERB BAG [rest...]``; returns the exit code."""
    verb, bag, rest = args.verb, str(args.bag), list(args.rest or [])
    if any(r in ('-h', '--help') for r in rest):
        parser = _play_parser() if verb == 'play' else None
        if parser is not None:
            parser.print_help()
            return 0
    from robot_control.bag import BagError, UnsafeBagError
    from robot_control.core.validation import ConfigError
    if verb in ('info', 'reindex'):
        # They print the reader's warnings themselves (stdout); logging's last-resort
        # handler would repeat each one, unprefixed, on stderr.
        logging.getLogger('robot_control.bag').addHandler(logging.NullHandler())
    try:
        from robot_control.bag.reader import require_utf8_path
        require_utf8_path(bag)
        return _VERBS[verb](bag, rest)
    except _UsageError as exc:
        _err(verb, f'{exc} (see robot-control bag {verb} BAG --help)' if verb == 'play' else exc)
        return EXIT_USAGE
    except UnsafeBagError as exc:  # refused before any of its files was opened
        _err(verb, exc)
        return EXIT_USAGE
    except (BagError, ConfigError) as exc:
        _err(verb, exc)
        return EXIT_BAD_INPUT
    except OSError as exc:
        _err(verb, f'{bag}: {exc.strerror or exc}' + (f' ({exc.filename})' if exc.filename else ''))
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        _err(verb, 'interrupted')
        return 130
    except Exception as exc:  # a bug or an input nobody anticipated: still one line
        if os.environ.get('ROBOT_CONTROL_DEBUG'):
            traceback.print_exc()
        _err(verb, f'{bag}: cannot {verb} this bag ({type(exc).__name__}: {exc})')
        return EXIT_BAD_INPUT

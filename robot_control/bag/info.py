"""``ros2 bag info`` for our bags, without ROS: :func:`bag_info` and :func:`format_info`.

Counts, times and sizes come from the files themselves (summary, or a scan of a bag whose
writer died), so the report is right even when ``metadata.yaml`` is missing or stale.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from .reader import BagReader, one_line

__all__ = ['bag_info', 'damage', 'format_info']

_INDENT = ' ' * 19  # width of 'Topic information: ', as ros2 bag info aligns continuations


def bag_info(path: str | Path, *, verify: bool = True) -> dict[str, Any]:
    """Facts of a bag as plain data (``ros2 bag info``'s fields plus QoS and health).

    ``verify`` reads every chunk and checks its CRC, so that counts are what can really be
    read; without it the summary is trusted and ``chunks_verified`` is False.
    """
    with BagReader(path, verify_chunks=verify) as bag:
        start, end = bag.start_time_ns, bag.end_time_ns
        base = bag.directory
        return {
            'path': str(bag.path),
            'files': [str(p.relative_to(base)) if base else p.name for p in bag.files],
            'bag_size': bag.bag_size,
            'storage_id': bag.storage_identifier,
            'ros_distro': bag.ros_distro or 'unknown',
            'duration_ns': bag.duration_ns,
            'start_ns': start,
            'end_ns': end,
            'message_count': bag.message_count,
            'topics': [
                {'name': t.name, 'type': t.type, 'count': t.count,
                 'serialization_format': t.serialization_format,
                 'qos': [q.to_dict() for q in t.qos],
                 'type_description_hash': t.type_description_hash}
                for t in bag.topics.values()
            ],
            'indexed': bag.indexed,
            'complete': bag.complete,
            'chunks_verified': bag.chunks_verified,
            'chunk_count': bag.chunk_count,
            'unreadable_chunks': bag.unreadable_chunks,
            'lost_messages': bag.lost_messages,
            'lost_unknown': bag.lost_unknown,
            'warnings': list(bag.warnings),
        }


def _size(n: int) -> str:
    value, units = float(n), ('B', 'KiB', 'MiB', 'GiB', 'TiB')
    index = 0
    while value >= 1024 and index < len(units) - 1:
        value /= 1024
        index += 1
    return f'{value:.0f} {units[index]}' if index == 0 else f'{value:.1f} {units[index]}'


def _seconds(ns: int) -> str:
    sec, rem = divmod(ns, 1_000_000_000)
    return f'{sec}.{rem:09d}'


def _stamp(ns: int | None) -> str:
    if ns is None:
        return '-'
    local = time.localtime(ns // 1_000_000_000)
    # rosbag2 prints '%b %e %Y %H:%M:%S.<frac> (<epoch>)' in local time.
    date = (time.strftime('%b ', local) + f'{local.tm_mday:2d}'
            + time.strftime(' %Y %H:%M:%S', local))
    return f'{date}.{ns % 1_000_000_000:09d} ({_seconds(ns)})'


def _duration(value: Any) -> str | None:
    """A QoS duration as text; None for unspecified (0) and infinite, which say nothing."""
    if not isinstance(value, dict):
        return None
    ns = int(value.get('sec', 0)) * 1_000_000_000 + int(value.get('nsec', 0))
    return None if ns <= 0 or ns >= 9_223_372_036_854_775_807 else f'{ns / 1e9:g} s'


def _qos(profile: dict[str, Any]) -> str:
    """Every field a profile holds: reliability, durability, history (which DDS does not
    advertise for a remote writer: a recorder cannot know it), then deadline, lifespan and
    liveliness where they are set."""
    history = profile['history']
    if history == 'keep_last':
        history = f"keep_last({profile['depth']})"
    elif history in ('unknown', 'system_default'):
        history = 'history not advertised'
    parts = [str(profile['reliability']), str(profile['durability']), str(history)]
    for key in ('deadline', 'lifespan'):
        text = _duration(profile.get(key))
        if text:
            parts.append(f'{key} {text}')
    liveliness = profile.get('liveliness')
    lease = _duration(profile.get('liveliness_lease_duration'))
    if liveliness not in (None, 'automatic', 'system_default', 'unknown') or lease:
        parts.append(f'liveliness {liveliness}' + (f' (lease {lease})' if lease else ''))
    return ', '.join(parts)


def format_info(info: dict[str, Any]) -> str:
    """The text ``ros2 bag info`` prints, plus one ``QoS:`` line per offered profile."""
    lines = ['']
    files = info['files'] or ['']
    lines.append(f'Files:             {files[0]}')
    lines += [_INDENT + f for f in files[1:]]
    lines.append(f"Bag size:          {_size(info['bag_size'])}")
    lines.append(f"Storage id:        {info['storage_id']}")
    lines.append(f"ROS Distro:        {info['ros_distro']}")
    lines.append(f"Duration:          {_seconds(info['duration_ns'])}s")
    lines.append(f"Start:             {_stamp(info['start_ns'])}")
    lines.append(f"End:               {_stamp(info['end_ns'])}")
    lines.append(f"Messages:          {info['message_count']}")
    topic_lines: list[str] = []
    for topic in info['topics']:
        topic_lines.append(f"Topic: {topic['name']} | Type: {topic['type']} | "
                           f"Count: {topic['count']} | "
                           f"Serialization Format: {topic['serialization_format']}")
        topic_lines += [f'  QoS: {_qos(q)}' for q in topic['qos']]
    lines.append('Topic information: ' + (topic_lines[0] if topic_lines else ''))
    lines += [_INDENT + line for line in topic_lines[1:]]
    lines.append('Services:          0')
    lines.append('Service information: ')
    lines.append('Chunk CRCs:        ' + _crc_line(info))
    if not info.get('indexed', True):
        lines.append('')
        lines.append('Warning: bag not finalized (no MCAP summary); run reindex to repair it.')
    lines += [f'Warning: {one_line(w)}' for w in info.get('warnings', [])]
    if info.get('unreadable_chunks'):
        lines.append(f'Warning: {damage(info)}')
    return '\n'.join(lines) + '\n'


def _crc_line(info: dict[str, Any]) -> str:
    if not info.get('chunks_verified'):
        return 'not verified (counts are what the summary says)'
    bad, total = info.get('unreadable_chunks', 0), info.get('chunk_count', 0)
    return f'verified, {total - bad} of {total} chunks readable'


def damage(info: dict[str, Any]) -> str:
    """One line on the unreadable chunks of a bag_info() result ('' if there are none)."""
    bad = info.get('unreadable_chunks', 0)
    if not bad:
        return ''
    lost = info.get('lost_messages', 0)
    count = f'at least {lost}' if info.get('lost_unknown') else str(lost)
    return (f'{bad} of {info.get("chunk_count", bad)} chunks unreadable (corrupt: CRC '
            f'mismatch or bad compression); {count} messages lost, the '
            f'{info["message_count"]} above are the readable ones; run reindex to keep '
            'only those')

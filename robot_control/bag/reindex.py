"""Repair a bag whose writer died: rebuild its MCAP summary and its ``metadata.yaml``.

Every chunk is read and CRC-checked. A file lacking a valid summary or holding an unreadable
chunk is rewritten: the messages of all readable chunks are copied unchanged (order, stamps,
bytes, schemas, channels) to a temporary file, fsynced, read back, and atomically renamed over
the old name only if it holds exactly those messages. Sound files are left untouched.

Originals are kept as ``<name>.mcap.orig`` (a hard link; other tools may salvage the torn
chunk) unless ``keep_original=False``; ``metadata.yaml`` lists only the repaired files. A file
a live BagWriter still holds (its ``flock``) is refused. ``metadata.yaml`` is then rebuilt from
the files' contents, keeping ``custom_data`` and ``ros_distro``. See docs/bags.md.
"""
from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from .reader import (
    McapFile,
    UnsafeBagError,
    open_regular,
    parse_qos_profiles,
    resolve_bag_files,
)
from .writer import (
    LIBRARY,
    MCAP_PROFILE,
    RESERVE_NAME,
    ROS_DISTRO,
    BagError,
    FileRecord,
    TopicRecord,
    bag_metadata,
    dump_yaml,
    fsync_directory,
    is_being_written,
    write_metadata_file,
)

__all__ = ['reindex']

_COMPRESSION = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                '': CompressionType.NONE}


def reindex(path: str | Path, *, keep_original: bool = True) -> dict[str, Any]:
    """Repair the bag at ``path`` (bag directory, or one of its .mcap files).

    Returns a summary: ``path`` (bag directory), ``metadata`` (metadata.yaml path),
    ``message_count``, ``topics`` (name -> count), ``start_ns``, ``duration_ns``,
    ``rewritten`` (file names given a new summary), ``originals`` (kept copies),
    ``salvaged`` (file name -> ``unreadable_chunks``, ``kept``, ``lost_messages``,
    ``lost_unknown`` for files with corrupt chunks), ``removed_reserve`` (a crashed
    recorder's disk-full reserve was deleted) and ``warnings``.
    """
    given = Path(path)
    warnings: list[str] = []
    directory, old_meta, paths = resolve_bag_files(given, warnings)
    if directory is None:
        # One .mcap file: its directory is the bag.  If that directory's metadata.yaml
        # lists the file, the bag is every file listed there; otherwise just this file
        # (never sweep in unrelated .mcap files lying next to it).
        directory = given.parent
        if (directory / 'metadata.yaml').is_file():
            try:
                _, listed_meta, listed = resolve_bag_files(directory, warnings)
            except UnsafeBagError:
                raise  # never repair a file beside a hostile metadata.yaml
            except BagError as exc:
                warnings.append(str(exc))
            else:
                if any(p.resolve() == given.resolve() for p in listed):
                    old_meta, paths = listed_meta, listed

    for p in paths:
        if is_being_written(p):
            raise BagError(f'{p}: still being recorded by a live process; not reindexing')
    sources: list[McapFile] = []
    try:
        for p in paths:
            sources.append(McapFile.open(p))
            sources[-1].verify()  # a valid summary does not vouch for the chunks' bytes
        for src in sources:
            warnings += src.warnings
        info = _metadata_for(sources, old_meta)
        rewritten: list[str] = []
        originals: list[str] = []
        salvaged: dict[str, dict[str, Any]] = {}
        for src in sources:
            if src.indexed and not src.bad_chunks:
                continue
            original = _rewrite(src, info, keep_original)
            rewritten.append(src.path.name)
            if original is not None:
                originals.append(original.name)
            if src.bad_chunks:
                salvaged[src.path.name] = {
                    'unreadable_chunks': len(src.bad_chunks), 'kept': src.message_count,
                    'lost_messages': src.lost_messages, 'lost_unknown': src.lost_unknown}
    finally:
        for src in sources:
            src.close()

    meta_file = write_metadata_file(directory, info)
    # a crashed recorder leaves its disk-full reserve behind; no writer is live (checked above)
    reserve = directory / RESERVE_NAME
    removed_reserve = reserve.is_file() and not reserve.is_symlink()
    if removed_reserve:
        reserve.unlink()
    return {
        'path': directory,
        'metadata': meta_file,
        'message_count': info['message_count'],
        'topics': {t['topic_metadata']['name']: t['message_count']
                   for t in info['topics_with_message_count']},
        'start_ns': info['starting_time']['nanoseconds_since_epoch'],
        'duration_ns': info['duration']['nanoseconds'],
        'rewritten': rewritten,
        'originals': originals,
        'salvaged': salvaged,
        'removed_reserve': removed_reserve,
        'warnings': warnings,
    }


def _metadata_for(sources: list[McapFile], old: Mapping[str, Any] | None) -> dict[str, Any]:
    """metadata.yaml content for the messages the files really hold."""
    embedded: dict[str, Any] = {}
    for src in sources:
        embedded.update({k: v for k, v in (src.rosbag2 or {}).items() if v not in (None, '')})
    previous = dict(old or {})

    topics: dict[str, TopicRecord] = {}
    for src in sources:
        for cid, channel in src.channels.items():
            record = topics.get(channel.topic)
            if record is None:
                schema = src.schemas.get(channel.schema_id)
                try:
                    qos = parse_qos_profiles(channel.metadata.get('offered_qos_profiles', ''),
                                             f'{src.path}: offered_qos_profiles')
                except BagError:
                    qos = []
                record = TopicRecord(
                    name=channel.topic, type=schema.name if schema else '', qos=qos,
                    type_description_hash=channel.metadata.get('topic_type_hash', ''),
                    serialization_format=channel.message_encoding)
                topics[channel.topic] = record
            record.message_count += src.counts.get(cid, 0)
    files = [FileRecord(src.path.name, src.message_count, src.start, src.end)
             for src in sources]
    custom = previous.get('custom_data') or embedded.get('custom_data') or None
    distro = previous.get('ros_distro') or embedded.get('ros_distro') or ROS_DISTRO
    return bag_metadata(list(topics.values()), files,
                        custom_data=custom if isinstance(custom, dict) else None,
                        ros_distro=str(distro))


def _rewrite(src: McapFile, info: Mapping[str, Any], keep_original: bool) -> Path | None:
    """Copy the readable part of ``src`` into a fully indexed file under the same name."""
    target = src.path
    # mkstemp in the bag directory: a fresh name opened O_EXCL, never a planted symlink.
    fd, name = tempfile.mkstemp(prefix=f'.{target.name}.', suffix='.reindex.tmp',
                                dir=target.parent)
    tmp = Path(name)
    try:
        with os.fdopen(fd, 'wb') as out:
            writer = Writer(out, compression=_COMPRESSION.get(src.chunk_compression,
                                                              CompressionType.ZSTD))
            writer.start(profile=src.profile or MCAP_PROFILE, library=src.library or LIBRARY)
            schema_ids = {old: writer.register_schema(s.name, s.encoding, s.data)
                          for old, s in sorted(src.schemas.items())}
            channel_ids = {old: writer.register_channel(c.topic, c.message_encoding,
                                                        schema_ids.get(c.schema_id, 0),
                                                        dict(c.metadata))
                           for old, c in sorted(src.channels.items())}
            written = 0
            for message in src.iter_file_order():
                writer.add_message(channel_ids[message.channel_id], message.log_time,
                                   message.data, message.publish_time, message.sequence)
                written += 1
            writer.add_metadata('rosbag2', {'serialized_metadata': dump_yaml(dict(info))})
            writer.finish()
            out.flush()
            os.fsync(out.fileno())
        _verify(tmp, src, written)
        original = _keep_original(target) if keep_original else None
        os.replace(tmp, target)
        fsync_directory(target.parent)
        return original
    finally:
        tmp.unlink(missing_ok=True)


def _verify(tmp: Path, src: McapFile, written: int) -> None:
    check = McapFile.open(tmp)
    try:
        if not check.indexed or not check.message_count == written == src.message_count:
            raise BagError(f'{src.path}: repaired copy failed verification; original kept')
    finally:
        check.close()


def _keep_original(target: Path) -> Path:
    """Hard-link ``target`` to a free ``<name>.orig[.N]`` (copy if links are unsupported).

    A name that exists in any form (a symlink, even dangling, a FIFO) is skipped, and the
    copy is created O_EXCL|O_NOFOLLOW: nothing is ever written through a planted link."""
    for n in range(1000):
        candidate = target.with_name(f'{target.name}.orig' + (f'.{n}' if n else ''))
        if os.path.lexists(candidate):
            continue
        try:
            os.link(target, candidate, follow_symlinks=False)
            return candidate
        except FileExistsError:
            continue
        except OSError:
            pass
        try:
            fd = os.open(candidate, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW
                         | os.O_CLOEXEC, 0o644)
        except FileExistsError:
            continue
        with os.fdopen(fd, 'wb') as out, os.fdopen(open_regular(target), 'rb') as src:
            shutil.copyfileobj(src, out)
            out.flush()
            os.fsync(out.fileno())
        return candidate
    raise BagError(f'{target}: no free name for the original ({target.name}.orig.N)')

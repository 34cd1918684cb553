"""Read rosbag2 MCAP bags, including ones whose writer died before writing the summary.

:class:`BagReader` opens a bag directory (with or without ``metadata.yaml``) or a bare
``.mcap`` file and yields messages in log-time order.

Each MCAP file is opened *indexed* (the footer points at a usable summary; chunks are read on
demand, in time order) or, without a usable summary (the writer was killed, or the summary is
damaged), *scanned*: walked record by record from the start, trusting no offset the file does
not prove, up to the first incomplete or corrupt record (see ``_scan``).

Problems found while reading are collected in :attr:`BagReader.warnings` (and logged); only
unusable inputs raise, as :class:`~robot_control.bag.writer.BagError` with a one-line message.
See docs/bags.md and docs/safety.md (hostile and damaged bags).
"""
from __future__ import annotations

import heapq
import io
import logging
import os
import re
import stat
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO, Any, NamedTuple

import yaml
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    Header,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
)
from mcap.stream_reader import breakup_chunk

from .writer import BagError, QosProfile, load_qos_profiles

__all__ = ['BagReader', 'BagMessage', 'TopicInfo', 'BagError', 'UnsafeBagError', 'MCAP_MAGIC',
           'METADATA_MAX_BYTES', 'load_bag_yaml', 'one_line', 'parse_qos_profiles',
           'open_regular', 'read_bag_file', 'require_utf8_path']

_log = logging.getLogger(__name__)

MCAP_MAGIC = b'\x89MCAP0\r\n'
_RECORD_HEAD = struct.Struct('<BQ')
#: A chunk claiming more than this uncompressed is corrupt (writers use KiB to a few MiB):
#: with the records parsed from it, reading one chunk stays under MEMORY_BOUND_BYTES.
_CHUNK_MAX_BYTES = 32 << 20
#: Decompression output is produced in pieces of this size, never more than declared + 1.
_PIECE_BYTES = 1 << 20
#: What reading one bag may hold in memory beyond the interpreter (docs/bags.md).
MEMORY_BOUND_BYTES = 256 << 20
# Footer record (opcode, length, summary_start, summary_offset_start, crc) + closing magic.
_FOOTER = struct.Struct('<BQQQI')
_FOOTER_SIZE = _FOOTER.size + len(MCAP_MAGIC)


#: Cap on a metadata.yaml (and on any YAML text inside a file): rosbag2's are a few KiB, a
#: thousand topics with QoS stay under 2 MiB; past this the file is not a bag's metadata.
METADATA_MAX_BYTES = 4 * 1024 * 1024
#: Nesting deeper than this is no rosbag2 metadata (it has 5 levels) and would only recurse.
_YAML_MAX_DEPTH = 32
#: Longest error or warning line the bag tools print.
MESSAGE_MAX_CHARS = 1000


class UnsafeBagError(BagError):
    """A bag refused as hostile (a file outside its directory, a YAML bomb): never opened."""


def one_line(message: object, limit: int = MESSAGE_MAX_CHARS) -> str:
    """``message`` on one line of at most ``limit`` characters (a hostile bag can put
    megabytes into a path or a value that ends up in an error)."""
    text = str(message)
    # Cut before splitting: whitespace-splitting a 300 MB string is itself the problem.
    head = ' '.join(text[:limit * 2].split())
    if len(head) <= limit and len(text) <= limit * 2:
        return head
    return head[:limit - 24].rstrip() + f' ... ({len(text)} chars)'


def require_utf8_path(path: str | Path, what: str = 'bag path') -> str:
    """``path`` as text if its name is UTF-8; BagError (one line, bytes escaped) if not.

    ROS parameters, YAML, JSON and plot labels are UTF-8 text: an undecodable name (bytes
    the file system allows) cannot be passed on, so it is refused where it enters."""
    text = os.fspath(path)
    try:
        text.encode('utf-8')
    except UnicodeEncodeError:
        shown = os.fsencode(text).decode('utf-8', 'backslashreplace')
        raise BagError(f'{shown}: the {what} is not valid UTF-8; rename it') from None
    return text


def open_regular(path: Path, *, follow: bool = True) -> int:
    """A read-only descriptor of ``path`` if it is a regular file; BagError otherwise.

    Opened non-blocking (a FIFO named like a bag file never hangs the open), and, with
    ``follow=False``, refusing a symlink; the type is checked on the open descriptor."""
    flags = os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC | (0 if follow else os.O_NOFOLLOW)
    try:
        fd = os.open(path, flags)
    except OSError as exc:
        raise BagError(f'{path}: cannot open: {exc.strerror or exc}') from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise UnsafeBagError(f'{path}: refusing it: not a regular file (a FIFO, device '
                                 'or directory is no part of a bag)')
        os.set_blocking(fd, True)
    except BaseException:
        os.close(fd)
        raise
    return fd


def read_bag_file(directory: Path, path: Path, cap: int) -> bytes | None:
    """The bytes of a small file of a bag (``run/*.json``, ``run/overrides.yaml``), or None
    when it does not exist; UnsafeBagError for one that resolves outside ``directory``, is
    no regular file or holds more than ``cap`` bytes.  Never reads more than ``cap`` + 1."""
    if not os.path.lexists(path):
        return None
    _inside(directory, path, str(path.relative_to(directory)))
    fd = open_regular(path)
    with os.fdopen(fd, 'rb') as f:
        data = f.read(cap + 1)
    if len(data) > cap:
        raise UnsafeBagError(f'{path}: refusing it: more than {cap} bytes')
    return data


def _check_yaml_events(text: str) -> None:
    """Refuse aliases and deep nesting, from libyaml's event stream (before anything is built).

    rosbag2 never writes aliases; they are how a 437-byte file expands into gigabytes.
    """
    depth = 0
    try:
        events = list(yaml.parse(text, Loader=_Loader))
    except yaml.YAMLError as exc:  # libyaml's own cap (1000 levels) comes before ours
        if 'nesting depth' in str(exc):
            raise UnsafeBagError(f'YAML nested deeper than {_YAML_MAX_DEPTH} levels') from None
        raise
    for event in events:
        if isinstance(event, yaml.AliasEvent):
            raise UnsafeBagError('YAML aliases are refused (rosbag2 never writes them)')
        if isinstance(event, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
            depth += 1
            if depth >= _YAML_MAX_DEPTH:
                raise UnsafeBagError(f'YAML nested deeper than {_YAML_MAX_DEPTH} levels')
        elif isinstance(event, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
            depth -= 1


_Loader = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)  # libyaml: a tenth of the time


def load_bag_yaml(text: str | bytes, where: str) -> Any:
    """Parse YAML from a bag: safe tags only, no aliases, bounded size and depth.

    UnsafeBagError for a hostile document, BagError for one that is merely not YAML.
    """
    if len(text) > METADATA_MAX_BYTES:
        raise UnsafeBagError(f'{where}: {len(text)} bytes of YAML, more than the '
                             f'{METADATA_MAX_BYTES // (1024 * 1024)} MiB a bag\'s metadata may hold')
    if isinstance(text, bytes):
        try:
            text = text.decode('utf-8')
        except UnicodeDecodeError:
            raise BagError(f'{where}: not UTF-8 text') from None
    try:
        _check_yaml_events(text)
        return yaml.load(text, Loader=_Loader)  # noqa: S506 (a safe loader)
    except UnsafeBagError as exc:
        raise UnsafeBagError(f'{where}: {exc}') from None
    except yaml.YAMLError as exc:
        raise BagError(f'{where}: not valid YAML ({one_line(exc, 80)})') from None


def parse_qos_profiles(value: Any, where: str) -> list[QosProfile]:
    """``offered_qos_profiles`` (a YAML string or a list), the string parsed by
    :func:`load_bag_yaml` so that channel metadata cannot carry a bomb either."""
    if isinstance(value, (str, bytes)) and value:
        value = load_bag_yaml(value, where) or []
    return load_qos_profiles(value)


class BagMessage(NamedTuple):
    """One stored message: ``data`` is the CDR payload exactly as recorded."""

    topic: str
    type_name: str
    data: bytes
    log_time_ns: int
    publish_time_ns: int


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag; ``count`` is what the files really hold."""

    name: str
    type: str
    serialization_format: str
    qos: tuple[QosProfile, ...]
    count: int
    type_description_hash: str = ''
    definition: str = ''
    schema_encoding: str = ''


@dataclass
class _ChunkRef:
    offset: int                      # start of the Chunk record
    start: int                       # earliest log time inside
    channels: frozenset[int] | None  # None: unknown (no message index), read it anyway
    #: channel -> offset of its MessageIndex record (summary files): counts a lost chunk.
    index_offsets: dict[int, int] = field(default_factory=dict)


@dataclass
class _LooseRef:
    """A Message record outside any chunk (unchunked files)."""

    offset: int
    log_time: int
    channel: int


def _parse_serialized_metadata(record: Metadata, warnings: list[str], where: str
                               ) -> dict[str, Any] | None:
    text = record.metadata.get('serialized_metadata', '')
    if not text:
        # Iron-era files kept only ROS_DISTRO in this record.
        distro = record.metadata.get('ROS_DISTRO')
        return {'ros_distro': distro} if distro else None
    try:
        data = load_bag_yaml(text, f'{where}: rosbag2 metadata record')
    except BagError as exc:
        warnings.append(f'{one_line(exc)}; ignored')
        return None
    if not isinstance(data, dict):
        return None
    if 'ROS_DISTRO' in record.metadata and not data.get('ros_distro'):
        data['ros_distro'] = record.metadata['ROS_DISTRO']
    return data


@dataclass
class McapFile:
    """One MCAP file: what it holds and where, without message data in memory."""

    path: Path
    stream: IO[bytes]
    size: int
    profile: str = ''
    library: str = ''
    indexed: bool = False
    #: The file ends properly (DataEnd or Footer reached, or a summary was read).
    complete: bool = False
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    start: int | None = None
    end: int | None = None
    chunks: list[_ChunkRef] = field(default_factory=list)
    loose: list[_LooseRef] = field(default_factory=list)
    chunk_compression: str = ''
    rosbag2: dict[str, Any] | None = None
    warnings: list[str] = field(default_factory=list)
    #: Offset where a scan stopped (end of the last good record).
    good_until: int = 0
    #: Chunks whose CRC failed or that would not decompress: offset -> reason.
    bad_chunks: dict[int, str] = field(default_factory=dict)
    #: Messages in those chunks (from their message indexes, or summary minus readable).
    lost_messages: int = 0
    #: Bad chunks whose message count is unknown (no readable message index).
    uncounted: set[int] = field(default_factory=set)
    #: Every chunk was read and its CRC checked (:meth:`verify`).
    verified: bool = False
    _after_bad: int | None = None    # scan: the bad chunk whose message indexes follow

    @classmethod
    def open(cls, path: Path) -> McapFile:
        fd = open_regular(path)
        stream: IO[bytes] = os.fdopen(fd, 'rb')
        size = os.fstat(fd).st_size
        self = cls(path, stream, size)
        try:
            self._open()
        except BaseException:
            stream.close()
            raise
        return self

    def close(self) -> None:
        self.stream.close()

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())

    # -- opening -------------------------------------------------------------------------

    def _open(self) -> None:
        if self.size == 0:
            raise BagError(f'{self.path}: empty file, not an MCAP bag')
        magic = self.stream.read(len(MCAP_MAGIC))
        if magic != MCAP_MAGIC:
            if len(magic) < len(MCAP_MAGIC) and MCAP_MAGIC.startswith(magic):
                raise BagError(f'{self.path}: truncated MCAP file ({self.size} bytes)')
            raise BagError(f'{self.path}: not an MCAP file (bad magic bytes)')
        head = self.stream.read(_RECORD_HEAD.size)
        if len(head) < _RECORD_HEAD.size:
            raise BagError(f'{self.path}: truncated MCAP file (no complete header record)')
        opcode, length = _RECORD_HEAD.unpack(head)
        if opcode != Opcode.HEADER or length > self.size:
            raise BagError(f'{self.path}: corrupt MCAP file (first record is not a header)')
        body = self.stream.read(length)
        if len(body) < length:
            raise BagError(f'{self.path}: truncated MCAP file (no complete header record)')
        try:
            header = Header.read(ReadDataStream(io.BytesIO(body)))
        except Exception:
            raise BagError(f'{self.path}: corrupt MCAP file (unreadable header)') from None
        self.profile, self.library = header.profile, header.library
        data_start = len(MCAP_MAGIC) + _RECORD_HEAD.size + length
        if not self._read_summary(data_start):
            self._scan(data_start)
        for message in self.warnings:
            _log.warning('%s', message)

    def _read_summary(self, data_start: int) -> bool:
        """Load the summary section; False when there is none worth trusting."""
        if self.size < data_start + _FOOTER_SIZE:
            return False
        self.stream.seek(self.size - _FOOTER_SIZE)
        tail = self.stream.read(_FOOTER_SIZE)
        if tail[-len(MCAP_MAGIC):] != MCAP_MAGIC:
            return False
        opcode, length, summary_start, _, _ = _FOOTER.unpack(tail[:_FOOTER.size])
        if opcode != Opcode.FOOTER or length != 20:
            return False
        if summary_start == 0 or not data_start <= summary_start < self.size - _FOOTER_SIZE:
            # A finished file without summary: its data section is still complete.
            return False
        try:
            self._load_summary(summary_start)
        except Exception as exc:
            self.warnings.append(f'{self.path}: summary unreadable ({exc!s:.80}); '
                                 'scanning the file instead')
            self._reset()
            return False
        return True

    def _load_summary(self, summary_start: int) -> None:
        stats: Statistics | None = None
        chunk_indexes: list[ChunkIndex] = []
        metadata_indexes: list[MetadataIndex] = []
        end = self.size - _FOOTER_SIZE
        for opcode, body, _ in self._records(summary_start, end):
            stream = ReadDataStream(io.BytesIO(body))
            if opcode == Opcode.SCHEMA:
                schema = Schema.read(stream)
                self.schemas[schema.id] = schema
            elif opcode == Opcode.CHANNEL:
                channel = Channel.read(stream)
                self.channels[channel.id] = channel
            elif opcode == Opcode.STATISTICS:
                stats = Statistics.read(stream)
            elif opcode == Opcode.CHUNK_INDEX:
                chunk_indexes.append(ChunkIndex.read(stream))
            elif opcode == Opcode.METADATA_INDEX:
                metadata_indexes.append(MetadataIndex.read(stream))
        if stats is None:
            raise ValueError('no statistics record')
        if stats.message_count and not chunk_indexes:
            raise ValueError('messages outside chunks')
        if stats.message_count != sum(stats.channel_message_counts.values()):
            raise ValueError('inconsistent statistics')
        for index in chunk_indexes:
            if not 0 < index.chunk_start_offset < summary_start:
                raise ValueError('chunk index points outside the data section')
            channels = frozenset(index.message_index_offsets) or None
            self.chunks.append(_ChunkRef(index.chunk_start_offset, index.message_start_time,
                                         channels, dict(index.message_index_offsets)))
            self.chunk_compression = self.chunk_compression or index.compression
        self.counts = {cid: n for cid, n in stats.channel_message_counts.items() if n}
        if stats.message_count:
            self.start, self.end = stats.message_start_time, stats.message_end_time
        for meta in metadata_indexes:
            if meta.name != 'rosbag2':
                continue
            for opcode, body, _ in self._records(meta.offset, meta.offset + meta.length):
                if opcode == Opcode.METADATA:
                    record = Metadata.read(ReadDataStream(io.BytesIO(body)))
                    self.rosbag2 = _parse_serialized_metadata(
                        record, self.warnings, str(self.path)) or self.rosbag2
        self.indexed = self.complete = True

    def _reset(self) -> None:
        self.schemas, self.channels, self.counts = {}, {}, {}
        self.chunks, self.loose = [], []
        self.start = self.end = None
        self.rosbag2 = None

    def _records(self, start: int, end: int) -> Iterator[tuple[int, bytes, int]]:
        """Whole records in [start, end): (opcode, body, offset); ValueError if cut."""
        pos = start
        while pos < end:
            self.stream.seek(pos)
            head = self.stream.read(_RECORD_HEAD.size)
            if len(head) < _RECORD_HEAD.size:
                raise ValueError(f'record header cut at offset {pos}')
            opcode, length = _RECORD_HEAD.unpack(head)
            if pos + _RECORD_HEAD.size + length > end:
                raise ValueError(f'record at offset {pos} runs past its section')
            body = self.stream.read(length)
            yield opcode, body, pos
            pos += _RECORD_HEAD.size + length

    def _scan(self, data_start: int) -> None:
        """Walk the data section; keep everything up to the first bad record.

        The walk stops cleanly at the first incomplete or corrupt record: every chunk before
        that point is kept; the chunk the writer was in the middle of is dropped."""
        pos = data_start
        self.stream.seek(pos)
        while True:
            head = self.stream.read(_RECORD_HEAD.size)
            if not head:
                self.warnings.append(f'{self.path}: file ends without summary or footer '
                                     f'(writer did not finish); read {pos} bytes')
                break
            if len(head) < _RECORD_HEAD.size:
                self._stop(pos, 'incomplete record header')
                break
            opcode, length = _RECORD_HEAD.unpack(head)
            if opcode == 0:
                # Opcode 0 is reserved: zero-filled space left by a crash, not a record.
                self._stop(pos, 'zero-filled or invalid data')
                break
            if pos + _RECORD_HEAD.size + length > self.size:
                self._stop(pos, f'incomplete {_opcode_name(opcode)} record')
                break
            body = self.stream.read(length)
            try:
                done = self._scan_record(opcode, body, pos)
            except Exception as exc:
                self._stop(pos, f'corrupt {_opcode_name(opcode)} record ({exc!s:.60})')
                break
            pos += _RECORD_HEAD.size + length
            self.good_until = pos
            if done:
                self.complete = True
                break
        self.good_until = max(self.good_until, data_start)

    def _stop(self, pos: int, why: str) -> None:
        self.warnings.append(f'{self.path}: stopped reading at byte {pos} of {self.size}: '
                             f'{why}; the messages before it are kept')

    def _scan_record(self, opcode: int, body: bytes, pos: int) -> bool:
        stream = ReadDataStream(io.BytesIO(body))
        if opcode == Opcode.SCHEMA:
            schema = Schema.read(stream)
            self.schemas[schema.id] = schema
        elif opcode == Opcode.CHANNEL:
            self._add_channel(Channel.read(stream))
        elif opcode == Opcode.MESSAGE:
            if len(body) < 22:
                raise ValueError('message record too short')
            message = Message.read(stream, len(body))
            self._check_channel(message.channel_id)
            self._count(message)
            self.loose.append(_LooseRef(pos, message.log_time, message.channel_id))
        elif opcode == Opcode.CHUNK:
            chunk = Chunk.read(stream)
            if not _chunk_framed(body):
                raise ValueError('chunk fields disagree with its record length')
            try:
                self._scan_chunk(chunk, pos)
            except Exception as exc:
                # Its length adds up, so the next record starts where it says: lose only
                # this chunk (a flipped bit), not everything after it.
                self._mark_bad(pos, exc)
                self._after_bad = pos
                return False
        elif opcode == Opcode.MESSAGE_INDEX and self._after_bad is not None:
            # The bad chunk's own index (written right after it) says what was in it.
            self.lost_messages += len(MessageIndex.read(stream).records)
            self.uncounted.discard(self._after_bad)
            return False
        elif opcode == Opcode.METADATA:
            record = Metadata.read(stream)
            if record.name == 'rosbag2':
                self.rosbag2 = _parse_serialized_metadata(
                    record, self.warnings, str(self.path)) or self.rosbag2
        elif opcode in (Opcode.DATA_END, Opcode.FOOTER):
            return True
        self._after_bad = None
        return False

    @property
    def lost_unknown(self) -> bool:
        """Some bad chunk's count is unknown: lost_messages is a lower bound."""
        return bool(self.uncounted)

    @property
    def chunk_total(self) -> int:
        """Chunks found, readable or not (verify() drops bad ones from ``chunks``)."""
        kept = {c.offset for c in self.chunks}
        return len(kept) + sum(offset not in kept for offset in self.bad_chunks)

    def _mark_bad(self, offset: int, exc: BaseException, lost: int | None = None) -> None:
        """Note an unreadable chunk once (however often it is met), with what it held."""
        if offset in self.bad_chunks:
            return
        reason = one_line(exc, 80) or type(exc).__name__
        self.bad_chunks[offset] = reason
        held = 'its messages skipped' if lost is None else f'{lost} messages in it skipped'
        self.warnings.append(f'{self.path}: chunk at byte {offset} is unreadable ({reason}); '
                             f'{held}')
        _log.warning('%s', self.warnings[-1])
        if lost is None:
            self.uncounted.add(offset)
        else:
            self.lost_messages += lost

    def verify(self) -> None:
        """Read every chunk and check its CRC; drop the unreadable ones and recount from the
        rest, so counts and times are what can really be read."""
        if self.verified:
            return
        before = self.message_count
        counts: dict[int, int] = {}
        times: list[int] = []
        good: list[_ChunkRef] = []
        for ref in self.chunks:
            try:
                records = self._read_chunk(ref)
            except Exception as exc:
                self._mark_bad(ref.offset, exc, self._indexed_count(ref))
                continue
            good.append(ref)
            for r in records:
                if isinstance(r, Message):
                    counts[r.channel_id] = counts.get(r.channel_id, 0) + 1
                    times.append(r.log_time)
        for loose in self.loose:
            counts[loose.channel] = counts.get(loose.channel, 0) + 1
            times.append(loose.log_time)
        self.chunks, self.counts = good, counts
        self.start, self.end = (min(times), max(times)) if times else (None, None)
        if self.indexed and self.bad_chunks:
            # The summary's count minus what was read: exact, whatever the indexes say.
            self.lost_messages = before - self.message_count
            self.uncounted.clear()
        self.verified = True

    def _indexed_count(self, ref: _ChunkRef) -> int | None:
        """Messages a chunk held, from its message index records; None if unknown."""
        if not ref.index_offsets:
            return None
        total = 0
        try:
            for offset in ref.index_offsets.values():
                self.stream.seek(offset)
                opcode, length = _RECORD_HEAD.unpack(self.stream.read(_RECORD_HEAD.size))
                end = offset + _RECORD_HEAD.size + length
                if opcode != Opcode.MESSAGE_INDEX or end > self.size:
                    return None
                body = self.stream.read(length)
                total += len(MessageIndex.read(ReadDataStream(io.BytesIO(body))).records)
        except Exception:
            return None
        return total

    def _scan_chunk(self, chunk: Chunk, pos: int) -> None:
        # Parse the whole chunk before keeping anything from it: all or nothing.
        records = _chunk_records(chunk)
        schemas = [r for r in records if isinstance(r, Schema)]
        channels = [r for r in records if isinstance(r, Channel)]
        messages = [r for r in records if isinstance(r, Message)]
        known = set(self.channels) | {c.id for c in channels}
        for message in messages:
            if message.channel_id not in known:
                raise ValueError(f'message on unknown channel {message.channel_id}')
        for schema in schemas:
            self.schemas[schema.id] = schema
        for channel in channels:
            self._add_channel(channel)
        for message in messages:
            self._count(message)
        if messages:
            self.chunks.append(_ChunkRef(pos, min(m.log_time for m in messages),
                                         frozenset(m.channel_id for m in messages)))
        self.chunk_compression = self.chunk_compression or chunk.compression

    def _add_channel(self, channel: Channel) -> None:
        if channel.schema_id and channel.schema_id not in self.schemas:
            raise ValueError(f'channel {channel.topic} refers to unknown schema')
        self.channels[channel.id] = channel

    def _check_channel(self, channel_id: int) -> None:
        if channel_id not in self.channels:
            raise ValueError(f'message on unknown channel {channel_id}')

    def _count(self, message: Message) -> None:
        self.counts[message.channel_id] = self.counts.get(message.channel_id, 0) + 1
        t = message.log_time
        self.start = t if self.start is None else min(self.start, t)
        self.end = t if self.end is None else max(self.end, t)

    # -- reading -------------------------------------------------------------------------

    def iter_file_order(self) -> Iterator[Message]:
        """Every kept message in the order it is stored (for rewriting a file)."""
        refs: list[tuple[int, _ChunkRef | _LooseRef]] = [(c.offset, c) for c in self.chunks]
        refs += [(m.offset, m) for m in self.loose]
        for _, ref in sorted(refs, key=lambda item: item[0]):
            if isinstance(ref, _ChunkRef):
                yield from (r for r in self._read_chunk(ref) if isinstance(r, Message))
            else:
                yield self._read_loose(ref)

    def iter_messages(self, channel_ids: frozenset[int] | None) -> Iterator[Message]:
        """Messages in log-time order (ties in file order), optionally only some channels."""
        heap: list[tuple[int, int, int, Any]] = []
        for chunk in self.chunks:
            if channel_ids is None or chunk.channels is None or chunk.channels & channel_ids:
                heap.append((chunk.start, chunk.offset, -1, chunk))
        for loose in self.loose:
            if channel_ids is None or loose.channel in channel_ids:
                heap.append((loose.log_time, loose.offset, 0, loose))
        heapq.heapify(heap)
        while heap:
            _, offset, _, item = heapq.heappop(heap)
            if isinstance(item, Message):
                yield item
            elif isinstance(item, _LooseRef):
                yield self._read_loose(item)
            else:
                try:
                    records = self._read_chunk(item)
                except Exception as exc:
                    self._mark_bad(offset, exc, self._indexed_count(item))
                    continue
                for index, record in enumerate(records):
                    if isinstance(record, Message) and (
                            channel_ids is None or record.channel_id in channel_ids):
                        heapq.heappush(heap, (record.log_time, offset, index, record))

    def _read_chunk(self, ref: _ChunkRef) -> list[Any]:
        self.stream.seek(ref.offset)
        opcode, length = _RECORD_HEAD.unpack(self.stream.read(_RECORD_HEAD.size))
        if opcode != Opcode.CHUNK or ref.offset + _RECORD_HEAD.size + length > self.size:
            raise ValueError('not a complete chunk record')
        chunk = Chunk.read(ReadDataStream(io.BytesIO(self.stream.read(length))))
        return _chunk_records(chunk)

    def _read_loose(self, ref: _LooseRef) -> Message:
        self.stream.seek(ref.offset)
        _, length = _RECORD_HEAD.unpack(self.stream.read(_RECORD_HEAD.size))
        message: Message = Message.read(ReadDataStream(io.BytesIO(self.stream.read(length))), length)
        return message


def _chunk_records(chunk: Chunk) -> list[Any]:
    """The records of a chunk, its CRC checked; ValueError (or a codec's error) if bad."""
    data = _decompress(chunk)
    plain = Chunk(message_start_time=chunk.message_start_time,
                  message_end_time=chunk.message_end_time, uncompressed_size=len(data),
                  uncompressed_crc=chunk.uncompressed_crc, compression='', data=data)
    return breakup_chunk(plain, validate_crc=True)


def _decompress(chunk: Chunk) -> bytes:
    """The chunk's records, decompressed in bounded pieces: never more than
    min(_CHUNK_MAX_BYTES, declared size) + 1 bytes, whatever the compressed data holds."""
    declared = chunk.uncompressed_size
    if declared > _CHUNK_MAX_BYTES:
        raise ValueError(f'chunk claims {declared} bytes uncompressed (more than '
                         f'{_CHUNK_MAX_BYTES >> 20} MiB)')
    if chunk.compression == '':
        data = bytes(chunk.data)
    elif chunk.compression == 'zstd':
        data = _bounded_zstd(chunk.data, declared + 1)
    elif chunk.compression == 'lz4':
        data = _bounded_lz4(chunk.data, declared + 1)
    else:
        raise ValueError(f'unsupported chunk compression {one_line(chunk.compression, 40)!r}')
    if len(data) > declared:
        raise ValueError(f'chunk decompresses to more than the {declared} bytes it declares')
    if len(data) < declared:
        raise ValueError(f'chunk decompresses to {len(data)} bytes, it declares {declared}')
    return data


def _bounded_zstd(compressed: bytes, limit: int) -> bytes:
    import zstandard
    pieces: list[bytes] = []
    total = 0
    reader = zstandard.ZstdDecompressor().stream_reader(
        io.BytesIO(compressed), read_across_frames=True)
    with reader:
        while total < limit:
            piece = reader.read(min(_PIECE_BYTES, limit - total))
            if not piece:
                break
            pieces.append(piece)
            total += len(piece)
    return b''.join(pieces)


def _bounded_lz4(compressed: bytes, limit: int) -> bytes:
    import lz4.frame
    pieces: list[bytes] = []
    total = 0
    decompressor = lz4.frame.LZ4FrameDecompressor()
    data = compressed
    while total < limit and not decompressor.eof:
        piece = decompressor.decompress(data, max_length=min(_PIECE_BYTES, limit - total))
        data = b''
        if not piece:
            if decompressor.eof:
                break
            raise ValueError('truncated lz4 frame')
        pieces.append(piece)
        total += len(piece)
    return b''.join(pieces)


def _chunk_framed(body: bytes) -> bool:
    """A Chunk record body whose own fields add up to its length (so that skipping it
    lands on the next record): start, end, size (3 x u64), crc, compression, records."""
    if len(body) < 40:
        return False
    (compression_length,) = struct.unpack_from('<I', body, 28)
    if 32 + compression_length + 8 > len(body):
        return False
    (records_length,) = struct.unpack_from('<Q', body, 32 + compression_length)
    return bool(40 + compression_length + records_length == len(body))


def _opcode_name(opcode: int) -> str:
    try:
        return Opcode(opcode).name.lower()
    except ValueError:
        return f'opcode {opcode:#x}'


def _natural_key(path: Path) -> list[Any]:
    return [int(part) if part.isdigit() else part for part in re.split(r'(\d+)', path.name)]


def load_metadata_yaml(path: Path) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping of a metadata.yaml; BagError if unusable,
    UnsafeBagError if hostile (too big, aliases)."""
    try:
        with os.fdopen(open_regular(path), 'rb') as f:
            raw = f.read(METADATA_MAX_BYTES + 1)  # never read more than the cap
    except OSError as exc:
        raise BagError(f'{path}: unreadable metadata.yaml ({type(exc).__name__})') from None
    try:
        data = load_bag_yaml(raw, f'{path}')
    except UnsafeBagError:
        raise
    except BagError:
        raise BagError(f'{path}: unreadable metadata.yaml (not valid YAML)') from None
    info = data.get('rosbag2_bagfile_information') if isinstance(data, dict) else None
    if not isinstance(info, dict):
        raise BagError(f'{path}: not a rosbag2 metadata.yaml')
    return info


def resolve_bag_files(path: Path, warnings: list[str]
                      ) -> tuple[Path | None, dict[str, Any] | None, list[Path]]:
    """(bag directory, metadata.yaml mapping, mcap files) for a user-given path."""
    if not path.exists():
        raise BagError(f'{path}: no such file or directory')
    if path.is_file():
        if path.name == 'metadata.yaml':
            return resolve_bag_files(path.parent, warnings)
        return None, None, [path]
    if not path.is_dir():
        raise BagError(f'{path}: not a file or directory')
    meta_path = path / 'metadata.yaml'
    metadata: dict[str, Any] | None = None
    if meta_path.is_file():
        _inside(path, meta_path, 'metadata.yaml')
        try:
            metadata = load_metadata_yaml(meta_path)
        except UnsafeBagError:
            raise  # a hostile bag is refused whole, not read around
        except BagError as exc:
            warnings.append(f'{exc}; using the .mcap files found instead')
    if metadata is not None:
        storage = metadata.get('storage_identifier', 'mcap')
        if storage != 'mcap':
            raise BagError(f'{path}: storage {one_line(repr(storage), 60)} is not supported '
                           '(only mcap)')
        if metadata.get('compression_mode'):
            raise BagError(f'{path}: file/message-compressed bags are not supported')
        files = []
        listed = metadata.get('relative_file_paths') or []
        if not isinstance(listed, list):
            raise BagError(f'{path}: relative_file_paths in metadata.yaml is not a list')
        seen: dict[Path, object] = {}
        for rel in listed:
            listed_file = _listed_file(path, rel)
            real = listed_file.resolve()
            if real in seen:
                # Counted twice, played twice, reindexed with a doubled count: refused.
                raise BagError(f'{path}: metadata.yaml lists {one_line(rel, 120)} twice '
                               f'(as {one_line(seen[real], 120)} too); a bag lists each '
                               'file once')
            seen[real] = rel
            files.append(listed_file)
        if files:
            return path, metadata, files
    files = sorted((p for p in path.glob('*.mcap') if p.is_file()), key=_natural_key)
    if not files:
        raise BagError(f'{path}: not a rosbag2 bag (no metadata.yaml and no .mcap file)')
    for p in files:
        _inside(path, p, p.name)  # a symlink named x.mcap may point anywhere
    return path, metadata, files


def _inside(directory: Path, candidate: Path, shown: str) -> Path:
    """``candidate`` if it resolves (symlinks followed) to a path under ``directory``."""
    base = directory.resolve()
    real = candidate.resolve()
    if real == base or not real.is_relative_to(base):
        raise UnsafeBagError(f'{directory}: refusing {one_line(shown, 120)}: it resolves '
                             f'outside the bag directory')
    return candidate


def _listed_file(directory: Path, rel: object) -> Path:
    """The file a ``relative_file_paths`` entry names, refused unless inside the bag."""
    if not isinstance(rel, str) or not rel or '\0' in rel:
        raise BagError(f'{directory}: metadata.yaml lists a file name that is not a path '
                       f'({one_line(repr(rel), 60)})')
    if Path(rel).is_absolute():
        raise UnsafeBagError(f'{directory}: refusing {one_line(rel, 120)}: metadata.yaml '
                             'lists an absolute path; a bag lists files relative to itself')
    # Checked before the old-bag fallback below, so '../x/b_0.mcap' never reaches b_0.mcap.
    candidate = _inside(directory, directory / rel, rel)
    if not candidate.is_file() and (directory / Path(rel).name).is_file():
        candidate = _inside(directory, directory / Path(rel).name, rel)  # old: '<bag>/<file>'
    if not candidate.is_file():
        raise BagError(f'{directory}: file {one_line(rel, 120)} listed in metadata.yaml '
                       'is missing')
    return candidate


class BagReader:
    """Read a rosbag2 MCAP bag: a bag directory or one ``.mcap`` file.

    >>> with BagReader('run1') as bag:                       # doctest: +SKIP
    ...     for msg in bag.messages('/joint_states'):
    ...         print(msg.log_time_ns, len(msg.data))
    """

    def __init__(self, path: str | Path, *, verify_chunks: bool = False) -> None:
        """``verify_chunks``: read every chunk now and check its CRC, so that counts and
        times are what can be read (a summary is trusted otherwise; a bad chunk is then
        found, skipped and counted while reading messages)."""
        self.path = Path(path)
        self._warnings: list[str] = []
        self.directory, self.metadata, paths = resolve_bag_files(self.path, self._warnings)
        self._files: list[McapFile] = []
        try:
            for p in paths:
                self._files.append(McapFile.open(p))
                if verify_chunks:
                    self._files[-1].verify()
        except BaseException:
            self.close()
            raise
        self.topics = self._collect_topics()

    # -- summary -------------------------------------------------------------------------

    @property
    def warnings(self) -> list[str]:
        """Everything skipped or distrusted so far (opening, and messages read until now)."""
        return self._warnings + [w for f in self._files for w in f.warnings]

    @property
    def files(self) -> list[Path]:
        return [f.path for f in self._files]

    @property
    def indexed(self) -> bool:
        """Every file has a valid summary (nothing had to be scanned or was lost)."""
        return all(f.indexed for f in self._files)

    @property
    def complete(self) -> bool:
        """Every file's data section ends properly (no truncation found)."""
        return all(f.complete for f in self._files)

    @property
    def chunks_verified(self) -> bool:
        """Every chunk was read and its CRC checked (``verify_chunks=True``)."""
        return all(f.verified for f in self._files)

    @property
    def chunk_count(self) -> int:
        """Chunks found, readable or not."""
        return sum(f.chunk_total for f in self._files)

    @property
    def unreadable_chunks(self) -> int:
        """Chunks found unreadable so far (CRC mismatch, bad compression)."""
        return sum(len(f.bad_chunks) for f in self._files)

    @property
    def lost_messages(self) -> int:
        """Messages in the unreadable chunks found so far (a lower bound when
        :attr:`lost_unknown`)."""
        return sum(f.lost_messages for f in self._files)

    @property
    def lost_unknown(self) -> bool:
        return any(f.lost_unknown for f in self._files)

    @property
    def bag_size(self) -> int:
        return sum(f.size for f in self._files)

    @property
    def message_count(self) -> int:
        return sum(f.message_count for f in self._files)

    @property
    def start_time_ns(self) -> int | None:
        return min((f.start for f in self._files if f.start is not None), default=None)

    @property
    def end_time_ns(self) -> int | None:
        return max((f.end for f in self._files if f.end is not None), default=None)

    @property
    def duration_ns(self) -> int:
        start, end = self.start_time_ns, self.end_time_ns
        return 0 if start is None or end is None else end - start

    @property
    def storage_identifier(self) -> str:
        return 'mcap'

    def _embedded(self, key: str) -> Any:
        """A value of the rosbag2 record embedded in the files (last file wins)."""
        for f in reversed(self._files):
            if f.rosbag2 and f.rosbag2.get(key) not in (None, ''):
                return f.rosbag2[key]
        return None

    @property
    def ros_distro(self) -> str | None:
        value = (self.metadata or {}).get('ros_distro') or self._embedded('ros_distro')
        return str(value) if value else None

    @property
    def custom_data(self) -> dict[str, str]:
        value = (self.metadata or {}).get('custom_data') or self._embedded('custom_data')
        return {str(k): str(v) for k, v in value.items()} if isinstance(value, dict) else {}

    def file_stats(self) -> list[dict[str, Any]]:
        """Per file: path, size, message_count, start/end (ns or None), indexed, complete."""
        return [{'path': f.path, 'size': f.size, 'message_count': f.message_count,
                 'start_ns': f.start, 'end_ns': f.end, 'indexed': f.indexed,
                 'complete': f.complete} for f in self._files]

    def _collect_topics(self) -> dict[str, TopicInfo]:
        declared: dict[str, dict[str, Any]] = {}
        sources = [self.metadata] + [f.rosbag2 for f in self._files]
        # metadata.yaml overrides what the files embed, as in rosbag2.
        for source in reversed([s for s in sources if s]):
            for entry in source.get('topics_with_message_count') or []:
                meta = entry.get('topic_metadata') if isinstance(entry, dict) else None
                if isinstance(meta, dict) and meta.get('name'):
                    declared.setdefault(str(meta['name']), {}).update(meta)

        found: dict[str, dict[str, Any]] = {}
        for f in self._files:
            for cid, channel in f.channels.items():
                schema = f.schemas.get(channel.schema_id)
                slot = found.setdefault(channel.topic, {
                    'type': schema.name if schema else '',
                    'format': channel.message_encoding,
                    'qos': channel.metadata.get('offered_qos_profiles', ''),
                    'hash': channel.metadata.get('topic_type_hash', ''),
                    'definition': schema.data.decode('utf-8', 'replace') if schema else '',
                    'encoding': schema.encoding if schema else '',
                    'count': 0})
                slot['count'] += f.counts.get(cid, 0)

        topics: dict[str, TopicInfo] = {}
        for name in list(declared) + [n for n in found if n not in declared]:
            meta, chan = declared.get(name, {}), found.get(name, {})
            # A v9 list, or a v4..8 YAML string (integers); parse_qos_profiles takes both.
            qos_source = meta.get('offered_qos_profiles') or chan.get('qos', '')
            try:
                qos = tuple(parse_qos_profiles(qos_source, 'offered_qos_profiles'))
            except BagError as exc:
                self._warnings.append(f'topic {one_line(name, 80)}: {one_line(exc)}; '
                                      'QoS left empty')
                qos = ()
            topics[name] = TopicInfo(
                name=name,
                type=str(meta.get('type') or chan.get('type', '')),
                serialization_format=str(meta.get('serialization_format')
                                         or chan.get('format', '')),
                qos=qos,
                count=int(chan.get('count', 0)),
                type_description_hash=str(meta.get('type_description_hash')
                                          or chan.get('hash', '')),
                definition=str(chan.get('definition', '')),
                schema_encoding=str(chan.get('encoding', '')))
        return topics

    # -- messages ------------------------------------------------------------------------

    def messages(self, topics: str | Iterable[str] | None = None) -> Iterator[BagMessage]:
        """Messages in log-time order, all topics or only ``topics``."""
        wanted = None if topics is None else (
            {topics} if isinstance(topics, str) else set(topics))
        iterators = []
        for f in self._files:
            ids = None if wanted is None else frozenset(
                cid for cid, ch in f.channels.items() if ch.topic in wanted)
            if ids is not None and not ids:
                continue
            iterators.append(self._file_messages(f, ids))
        yield from heapq.merge(*iterators, key=lambda m: m.log_time_ns)

    def _file_messages(self, f: McapFile, ids: frozenset[int] | None) -> Iterator[BagMessage]:
        types = {cid: (f.schemas[ch.schema_id].name if ch.schema_id in f.schemas else '')
                 for cid, ch in f.channels.items()}
        for message in f.iter_messages(ids):
            channel = f.channels.get(message.channel_id)
            if channel is None:
                continue
            yield BagMessage(channel.topic, types[message.channel_id], message.data,
                             message.log_time, message.publish_time)

    def __iter__(self) -> Iterator[BagMessage]:
        return self.messages()

    def close(self) -> None:
        for f in self._files:
            f.close()

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

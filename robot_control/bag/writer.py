"""rosbag2 (Jazzy, metadata version 9) MCAP bag writer, without rclpy.

:class:`BagWriter` writes a bag directory as ``rosbag2_storage_mcap`` does in Jazzy: one
``<name>_0.mcap`` and, once closed, ``metadata.yaml``. Message data is stored exactly as given:
CDR bytes with the 4-byte encapsulation header, as ``serialize_message`` returns them.

Crash safety: small chunks, written without a user-space buffer, so after a SIGKILL every
finished chunk is readable and :func:`robot_control.bag.reindex.reindex` rebuilds the rest.
A failed write (a full disk) raises :class:`BagWriteError`; :meth:`BagWriter.close` then
finishes the file in the room a preallocated ``.reserve`` file held for it.

This module also holds what reader, info and reindex share: :class:`BagError`,
:class:`QosProfile` and the metadata.yaml layout. See docs/bags.md (the layout, crash safety)
and docs/health.md (a full disk).
"""
from __future__ import annotations

import copy
import errno
import fcntl
import os
import tempfile
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import yaml
from mcap.data_stream import RecordBuilder
from mcap.writer import CompressionType, Writer

from .msgdefs import message_definition, type_description_hash

__all__ = [
    'BagError',
    'BagWriteError',
    'BagWriter',
    'QosProfile',
    'QosTime',
    'dump_qos_profiles',
    'load_qos_profiles',
    'METADATA_VERSION',
    'ROS_DISTRO',
]

#: rosbag2 metadata version written by Jazzy (9: QoS policies as names, not integers).
METADATA_VERSION = 9
ROS_DISTRO = 'jazzy'
#: ``starting_time`` rosbag2 writes for a bag with no message (``nanoseconds::max()``).
NO_MESSAGE_START = 2**63 - 1
MCAP_PROFILE = 'ros2'
SCHEMA_ENCODING = 'ros2msg'
SERIALIZATION_FORMAT = 'cdr'
LIBRARY = 'robot_control.bag'


class BagError(ValueError):
    """A bag cannot be read or written; the message is one line meant for users."""


class BagWriteError(BagError):
    """Writing stopped (the disk is full, or another OSError): the text says what failed, at
    which log time and what was saved; the writer takes no more messages."""

    def __init__(self, message: str, *, errno_: int | None, at_log_time_ns: int | None,
                 saved_messages: int, saved_end_ns: int | None) -> None:
        super().__init__(message)
        self.errno = errno_
        self.at_log_time_ns = at_log_time_ns
        self.saved_messages = saved_messages
        self.saved_end_ns = saved_end_ns

    @property
    def disk_full(self) -> bool:
        return self.errno in (errno.ENOSPC, errno.EDQUOT)


# ---------------------------------------------------------------------------------------
# QoS profiles
# ---------------------------------------------------------------------------------------

# Names as rmw_qos_*_policy_to_str spells them (rosbag2 >= metadata version 9), and the
# rmw enum values that version <= 8 bags stored instead.
_HISTORY = ('system_default', 'keep_last', 'keep_all', 'unknown')
_RELIABILITY = ('system_default', 'reliable', 'best_effort', 'unknown', 'best_available')
_DURABILITY = ('system_default', 'transient_local', 'volatile', 'unknown', 'best_available')
_LIVELINESS = ('system_default', 'automatic', 'manual_by_node', 'manual_by_topic', 'unknown',
               'best_available')


@dataclass(frozen=True)
class QosTime:
    """A QoS duration as rmw stores it; ``QosTime()`` is 'unspecified' (rmw default)."""

    sec: int = 0
    nsec: int = 0

    @classmethod
    def from_ns(cls, ns: int) -> QosTime:
        return cls(*divmod(int(ns), 1_000_000_000))

    @property
    def ns(self) -> int:
        return self.sec * 1_000_000_000 + self.nsec


#: ``RMW_DURATION_INFINITE``, what publishers on Jazzy usually report for deadline etc.
QOS_INFINITE = QosTime(9223372036, 854775807)


def _policy(value: object, names: tuple[str, ...], what: str) -> str:
    """Normalise a policy given as name (any case) or rmw integer to its rosbag2 name."""
    if isinstance(value, bool):
        raise BagError(f'invalid QoS {what}: {value!r}')
    if isinstance(value, int):
        if 0 <= value < len(names):
            return names[value]
        raise BagError(f'invalid QoS {what}: {value!r}')
    name = str(getattr(value, 'name', value)).lower()
    if name not in names:
        raise BagError(f'invalid QoS {what}: {value!r} (expected one of {", ".join(names)})')
    return name


@dataclass(frozen=True)
class QosProfile:
    """One offered QoS profile, in rosbag2's ``offered_qos_profiles`` vocabulary.

    Defaults are ``rmw_qos_profile_default`` (what ``rclpy.qos.QoSProfile(depth=10)`` is).
    Policies may be given as names (``'reliable'``), rmw integers or rclpy enum members; they
    are stored as the lower-case names rosbag2 Jazzy writes.
    """

    history: str = 'keep_last'
    depth: int = 10
    reliability: str = 'reliable'
    durability: str = 'volatile'
    deadline: QosTime = field(default_factory=QosTime)
    lifespan: QosTime = field(default_factory=QosTime)
    liveliness: str = 'system_default'
    liveliness_lease_duration: QosTime = field(default_factory=QosTime)
    avoid_ros_namespace_conventions: bool = False

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, 'history', _policy(self.history, _HISTORY, 'history'))
        set_(self, 'reliability', _policy(self.reliability, _RELIABILITY, 'reliability'))
        set_(self, 'durability', _policy(self.durability, _DURABILITY, 'durability'))
        set_(self, 'liveliness', _policy(self.liveliness, _LIVELINESS, 'liveliness'))
        if isinstance(self.depth, bool) or not isinstance(self.depth, int) or self.depth < 0:
            raise BagError(f'invalid QoS depth: {self.depth!r}')
        for name in ('deadline', 'lifespan', 'liveliness_lease_duration'):
            if not isinstance(getattr(self, name), QosTime):
                raise BagError(f'QoS {name} must be a QosTime, got {getattr(self, name)!r}')
        set_(self, 'avoid_ros_namespace_conventions', bool(self.avoid_ros_namespace_conventions))

    def to_dict(self) -> dict[str, Any]:
        """The mapping rosbag2 writes for one profile, keys in rosbag2's order."""
        def t(v: QosTime) -> dict[str, int]:
            return {'sec': v.sec, 'nsec': v.nsec}
        return {
            'history': self.history,
            'depth': self.depth,
            'reliability': self.reliability,
            'durability': self.durability,
            'deadline': t(self.deadline),
            'lifespan': t(self.lifespan),
            'liveliness': self.liveliness,
            'liveliness_lease_duration': t(self.liveliness_lease_duration),
            'avoid_ros_namespace_conventions': self.avoid_ros_namespace_conventions,
        }

    @classmethod
    def from_dict(cls, item: Mapping[str, Any]) -> QosProfile:
        """Parse one profile of a version 4..9 bag (names or integers)."""
        def t(v: Any) -> QosTime:
            return QosTime(int(v['sec']), int(v['nsec']))
        try:
            return cls(
                history=item['history'],
                depth=int(item['depth']),
                reliability=item['reliability'],
                durability=item['durability'],
                deadline=t(item['deadline']),
                lifespan=t(item['lifespan']),
                liveliness=item['liveliness'],
                liveliness_lease_duration=t(item['liveliness_lease_duration']),
                avoid_ros_namespace_conventions=bool(item['avoid_ros_namespace_conventions']),
            )
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, BagError):
                raise
            raise BagError(f'invalid offered_qos_profiles entry: {exc!r}') from None

    @classmethod
    def from_rclpy(cls, qos: Any) -> QosProfile:
        """Convert an ``rclpy.qos.QoSProfile`` (duck-typed: this package never imports rclpy)."""
        def t(duration: Any) -> QosTime:
            return QosTime.from_ns(getattr(duration, 'nanoseconds', duration))
        return cls(
            history=qos.history, depth=int(qos.depth), reliability=qos.reliability,
            durability=qos.durability, deadline=t(qos.deadline), lifespan=t(qos.lifespan),
            liveliness=qos.liveliness,
            liveliness_lease_duration=t(qos.liveliness_lease_duration),
            avoid_ros_namespace_conventions=bool(qos.avoid_ros_namespace_conventions))

    def to_yaml(self) -> str:
        """``offered_qos_profiles`` string for a topic offered with this one profile."""
        return dump_qos_profiles([self])

    @classmethod
    def from_yaml(cls, text: str) -> list[QosProfile]:
        """All profiles of an ``offered_qos_profiles`` string (it is a list)."""
        return load_qos_profiles(text)


def dump_qos_profiles(profiles: Sequence[QosProfile]) -> str:
    """The YAML string rosbag2 stores in the MCAP channel metadata.

    Same text as yaml-cpp's ``YAML::Dump`` of the sequence: block style, no trailing newline,
    ``[]`` when empty.
    """
    return dump_yaml([p.to_dict() for p in profiles]).rstrip('\n')


def load_qos_profiles(value: str | Sequence[Mapping[str, Any]] | None) -> list[QosProfile]:
    """Parse ``offered_qos_profiles``: a YAML string (channel metadata, metadata.yaml of
    version <= 8) or an already parsed list (metadata.yaml version 9)."""
    if value is None or value == '':
        return []
    if isinstance(value, str):
        try:
            value = yaml.safe_load(value)
        except yaml.YAMLError as exc:
            raise BagError(f'offered_qos_profiles is not valid YAML: {exc}') from None
        if value is None:
            return []
    if not isinstance(value, list):
        raise BagError(f'offered_qos_profiles must be a list, got {type(value).__name__}')
    return [QosProfile.from_dict(item) for item in value]


# ---------------------------------------------------------------------------------------
# metadata.yaml
# ---------------------------------------------------------------------------------------

class _Dumper(yaml.SafeDumper):
    """PyYAML emitter laid out like yaml-cpp: sequences indented under their key."""

    def increase_indent(self, flow: bool = False, indentless: bool = False) -> None:
        super().increase_indent(flow, False)


def _represent_str(dumper: yaml.SafeDumper, value: str) -> yaml.Node:
    # yaml-cpp writes empty strings as "" (PyYAML would write '').
    style = '"' if value == '' else None
    return dumper.represent_scalar('tag:yaml.org,2002:str', value, style=style)


def _represent_none(dumper: yaml.SafeDumper, _: None) -> yaml.Node:
    return dumper.represent_scalar('tag:yaml.org,2002:null', '~')


_Dumper.add_representer(str, _represent_str)
_Dumper.add_representer(type(None), _represent_none)


def dump_yaml(data: Any) -> str:
    return yaml.dump(data, Dumper=_Dumper, sort_keys=False, default_flow_style=False,
                     allow_unicode=True, width=2**31 - 1)


@dataclass
class TopicRecord:
    """What metadata.yaml says about one topic."""

    name: str
    type: str
    qos: list[QosProfile]
    type_description_hash: str = ''
    serialization_format: str = SERIALIZATION_FORMAT
    message_count: int = 0


@dataclass
class FileRecord:
    """What metadata.yaml says about one storage file."""

    path: str
    message_count: int
    start_ns: int | None
    end_ns: int | None


def bag_metadata(topics: Sequence[TopicRecord], files: Sequence[FileRecord], *,
                 custom_data: Mapping[str, str] | None = None,
                 ros_distro: str = ROS_DISTRO) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping of a Jazzy bag (keys in rosbag2's order)."""
    def span(start: int | None, end: int | None) -> tuple[int, int]:
        if start is None or end is None:
            return NO_MESSAGE_START, 0
        return start, end - start

    starts = [f.start_ns for f in files if f.start_ns is not None]
    ends = [f.end_ns for f in files if f.end_ns is not None]
    start, duration = span(min(starts, default=None), max(ends, default=None))
    return {
        'version': METADATA_VERSION,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': sum(f.message_count for f in files),
        'topics_with_message_count': [
            {
                'topic_metadata': {
                    'name': t.name,
                    'type': t.type,
                    'serialization_format': t.serialization_format,
                    'offered_qos_profiles': [q.to_dict() for q in t.qos],
                    'type_description_hash': t.type_description_hash,
                },
                'message_count': t.message_count,
            }
            for t in topics
        ],
        # Chunk compression is an MCAP storage setting; rosbag2 leaves these empty for it.
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [f.path for f in files],
        'files': [
            {
                'path': f.path,
                'starting_time': {'nanoseconds_since_epoch': span(f.start_ns, f.end_ns)[0]},
                'duration': {'nanoseconds': span(f.start_ns, f.end_ns)[1]},
                'message_count': f.message_count,
            }
            for f in files
        ],
        'custom_data': dict(custom_data) if custom_data else None,
        'ros_distro': ros_distro,
    }


def write_metadata_file(directory: Path, info: Mapping[str, Any]) -> Path:
    """Write ``metadata.yaml`` atomically: temp file, fsync, rename, fsync the directory."""
    target = directory / 'metadata.yaml'
    text = dump_yaml({'rosbag2_bagfile_information': dict(info)})
    # mkstemp: a fresh name, O_EXCL, so a planted symlink is never written through.
    fd, name = tempfile.mkstemp(prefix='.metadata.yaml.', suffix='.tmp', dir=directory)
    tmp = Path(name)
    try:
        with os.fdopen(fd, 'w', encoding='utf-8') as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)
    fsync_directory(directory)
    return target


def is_being_written(path: Path) -> bool:
    """True while a live :class:`BagWriter` holds ``path`` (its lock dies with the process)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC | os.O_NONBLOCK)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError:
        return False
    finally:
        os.close(fd)  # closing also releases our probe lock
    return False


def fsync_directory(directory: Path) -> None:
    """Make a rename in ``directory`` durable (best effort: not every FS allows it)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


# ---------------------------------------------------------------------------------------
# Writer
# ---------------------------------------------------------------------------------------

class _UnbufferedSink:
    """A write-only file with no user-space buffer.

    The MCAP writer hands over whole records (a chunk at a time), so unbuffered writes cost
    little and a killed process loses nothing the writer already emitted.  Deliberately not
    an ``io.RawIOBase``: the mcap library would wrap that in a BufferedWriter.
    """

    def __init__(self, path: Path, on_full: Callable[[OSError], bool] | None = None) -> None:
        self._on_full = on_full  # called on ENOSPC: True if it made room, and the write goes on
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o644)
        # Held while recording (the kernel drops it when the process dies): reindex uses it
        # to refuse rewriting a file that a live writer is still appending to.
        fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        self._pos = 0
        self._os_write = os.write  # a seam: tests put a disk that fills up here

    def write(self, data: bytes | bytearray | memoryview) -> int:
        view = memoryview(data)
        while view:
            try:
                n = self._os_write(self._fd, view)
            except OSError as exc:
                if exc.errno in (errno.ENOSPC,
                                 errno.EDQUOT) and self._on_full is not None and self._on_full(exc):
                    continue  # the record goes on where the short write stopped
                raise
            view = view[n:]
            self._pos += n
        return len(data)

    def truncate(self, pos: int) -> None:
        """Cut the file back to ``pos`` (a record boundary): drops a half-written chunk and
        gives its space back."""
        os.ftruncate(self._fd, pos)
        os.lseek(self._fd, pos, os.SEEK_SET)
        self._pos = pos

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def fsync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


_COMPRESSION = {None: CompressionType.NONE, 'none': CompressionType.NONE,
                'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4}

#: The preallocated file that keeps room for finishing a bag on a full disk.
RESERVE_NAME = '.reserve'
#: Its size: one chunk (``chunk_size``: the chunk being written when the disk fills is finished
#: in it), schemas and channels (about 10 KiB for the stack's five types), the rosbag2 record
#: and metadata.yaml (about 5 KiB each) with room to spare, plus each chunk's index entry
#: (about 120 B measured), grown in pages as chunks are written.
RESERVE_BASE = 48 * 1024
RESERVE_PER_CHUNK = 160
_PAGE = 4096


@dataclass
class _Saved:
    """What is whole on disk: the state at the end of the last complete chunk."""

    pos: int = 0
    count: int = 0
    topics: dict[str, int] = field(default_factory=dict)
    start: int | None = None
    end: int | None = None
    stats: Any = None   # the mcap writer's Statistics at that point
    chunks: int = 0


class _PackedRecord:
    """A summary record kept as its serialized bytes: writes them as they were."""

    __slots__ = ('data',)

    def __init__(self, data: bytes) -> None:
        self.data = data

    def write(self, builder: RecordBuilder) -> None:
        builder.write(self.data)


class _PackedChunkIndexes:
    """mcap.Writer's chunk-index list, kept as one buffer of the indexes' record bytes (about
    150 B a chunk for the stack's seven topics, against 510 B as ChunkIndex objects). mcap
    1.6 only appends to it and, at finish, iterates it to write each index into the summary:
    one packed record writes them all, in order."""

    def __init__(self) -> None:
        self.buffer = bytearray()
        self.count = 0

    def append(self, index: Any) -> None:
        builder = RecordBuilder()
        index.write(builder)
        self.buffer += builder.end()
        self.count += 1

    def __len__(self) -> int:
        return self.count

    def __iter__(self) -> Any:
        return iter([_PackedRecord(bytes(self.buffer))] if self.buffer else [])


class BagWriter:
    """Write a rosbag2 Jazzy MCAP bag directory.  Thread-safe; use as a context manager.

    ``chunk_size`` (bytes of uncompressed records) and ``max_chunk_age_s`` (wall time since
    a chunk got its first message, checked on each write) bound what a crash can lose.
    A topic that goes quiet keeps its last chunk open: call :meth:`flush` periodically.
    """

    def __init__(self, path: str | Path, *, chunk_size: int = 64 * 1024,
                 compression: Literal['zstd', 'lz4'] | None = 'zstd',
                 max_chunk_age_s: float | None = 0.25,
                 custom_data: Mapping[str, str] | None = None,
                 ros_distro: str = ROS_DISTRO) -> None:
        if compression not in _COMPRESSION:
            raise BagError(f'unsupported compression {compression!r} (zstd, lz4 or None)')
        if chunk_size <= 0:
            raise BagError(f'chunk_size must be positive, got {chunk_size}')
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f'{self.path} already exists; not overwriting a bag')
        self.custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self.ros_distro = ros_distro
        self._max_age_s = max_chunk_age_s
        self._lock = threading.Lock()
        self._topics: dict[str, TopicRecord] = {}
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._start: int | None = None
        self._end: int | None = None
        self._count = 0
        self._closed = False
        self._chunk_since: float | None = None
        self._chunk_pos = 0
        self._saved = _Saved()
        self.failure: BagWriteError | None = None
        #: After close: True when the file got its summary (after a failure too, if it fit).
        self.finalised = False
        self._reserve_path = self.path / RESERVE_NAME
        self._reserved = 0
        self._reserve_base = RESERVE_BASE + chunk_size
        self._full: OSError | None = None  # the disk filled; the reserve's room finished the write

        self.path.mkdir(parents=True)
        self.mcap_path = self.path / f'{self.path.name}_0.mcap'
        try:
            self._grow_reserve(self._reserve_base)
        except OSError as exc:
            raise BagError(f'{self.path}: cannot reserve {self._reserve_base // 1024} KiB to finish the bag: '
                           f'{exc.strerror or exc}') from None
        self._sink = _UnbufferedSink(self.mcap_path, self._on_full)
        self._mcap = Writer(self._sink, chunk_size=chunk_size,  # type: ignore[arg-type]
                            compression=_COMPRESSION[compression])
        # mcap keeps one ChunkIndex object per chunk until the summary (about 945 B each, a chunk
        # per 0.25 s: 13 MB an hour, measured in bench_soak); keep their record bytes instead
        self._mcap._Writer__chunk_indices = _PackedChunkIndexes()  # type: ignore[attr-defined]  # mcap 1.6 (pinned)
        self._mcap.start(profile=MCAP_PROFILE, library=LIBRARY)
        # rosbag2 records the (still empty) metadata at open: a crashed bag keeps
        # ros_distro and custom_data this way.
        self._write_rosbag2_record()
        self._commit()

    # -- public API ----------------------------------------------------------------------

    def add_topic(self, name: str, type_name: str,
                  qos: QosProfile | Sequence[QosProfile] | None = None, *,
                  definition: str | None = None, type_hash: str | None = None) -> None:
        """Declare a topic.  ``definition`` overrides the ``.msg`` lookup (which raises
        :class:`~robot_control.bag.msgdefs.MessageDefinitionError` when it fails)."""
        profiles = [qos] if isinstance(qos, QosProfile) else list(qos or [])
        if not all(isinstance(p, QosProfile) for p in profiles):
            raise BagError(f'qos of {name} must be QosProfile objects')
        if not name.startswith('/'):
            raise BagError(f'topic name must be absolute, got {name!r}')
        with self._lock:
            self._check_open()
            if name in self._topics:
                raise BagError(f'topic {name} already added')
            text = message_definition(type_name) if definition is None else definition
            digest = type_description_hash(type_name) if type_hash is None else type_hash
            schema_id = self._schemas.get(type_name)
            if schema_id is None:
                schema_id = self._mcap.register_schema(type_name, SCHEMA_ENCODING,
                                                       text.encode('utf-8'))
                self._schemas[type_name] = schema_id
            try:
                self._channels[name] = self._mcap.register_channel(
                    name, SERIALIZATION_FORMAT, schema_id,
                    {'offered_qos_profiles': dump_qos_profiles(profiles),
                     'topic_type_hash': digest})
            except OSError as exc:  # a chunk closed on size and did not fit
                self._fail(exc, None)
            self._topics[name] = TopicRecord(name, type_name, profiles, digest)
            self._check_saved()
            self._stop_if_full(None)

    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
        """Append one serialized (CDR) message received at ``log_time_ns``."""
        if log_time_ns < 0:
            raise BagError(f'log time must be >= 0 ns, got {log_time_ns}')
        publish = log_time_ns if publish_time_ns is None else publish_time_ns
        with self._lock:
            self._check_open()
            channel = self._channels.get(topic)
            if channel is None:
                raise BagError(f'topic {topic} was not added')
            self._topics[topic].message_count += 1
            self._count += 1
            self._start = log_time_ns if self._start is None else min(self._start, log_time_ns)
            self._end = log_time_ns if self._end is None else max(self._end, log_time_ns)
            try:
                self._mcap.add_message(channel, log_time_ns, bytes(data), publish)
                self._age_check()
            except OSError as exc:
                self._fail(exc, log_time_ns)
            self._stop_if_full(log_time_ns)

    def flush(self, fsync: bool = False) -> None:
        """Close the current chunk so everything written so far survives a crash.

        A no-op once closed, so a periodic timer may outlive the writer harmlessly.
        """
        with self._lock:
            if self._closed or self.failure is not None:
                return
            try:
                self._flush_chunk()
                if fsync:
                    self._sink.fsync()
            except OSError as exc:
                self._fail(exc, None)
            self._stop_if_full(None)

    def close(self) -> None:
        """Finish the MCAP file (summary, footer) and write metadata.yaml.  Idempotent.

        After a failed write it finishes what was saved, in the space the reserve held; if
        even that fails the file is left a valid prefix (``reindex`` recovers it) and the
        error is raised as :class:`BagWriteError`.  ``finalised`` says which.
        """
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._release_reserve()  # its room is what the summary and metadata.yaml need
            try:
                if self.failure is not None:
                    self._back_to_saved()
                else:
                    self._flush_chunk()  # the last chunk counts as saved once it is written
                self._write_rosbag2_record()
                self._mcap.finish()
                self._sink.fsync()
                self.finalised = True
            except OSError as exc:
                if self.failure is None:
                    self._record_failure(exc, None)
                self._sink.truncate(self._saved.pos)
                self._back_to_saved()
            finally:
                self._sink.close()
            try:
                write_metadata_file(self.path, self.metadata())
            except OSError as exc:
                if self.failure is None:
                    self._record_failure(exc, None)
                self.finalised = False
            if self.failure is not None and not self.finalised:
                raise self.failure

    def metadata(self) -> dict[str, Any]:
        """The ``rosbag2_bagfile_information`` mapping for what has been written so far."""
        files = [FileRecord(self.mcap_path.name, self._count, self._start, self._end)]
        return bag_metadata(list(self._topics.values()), files,
                            custom_data=self.custom_data, ros_distro=self.ros_distro)

    @property
    def message_count(self) -> int:
        return self._count

    @property
    def topic_counts(self) -> dict[str, int]:
        return {name: t.message_count for name, t in self._topics.items()}

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        # Finish the file even on error: what was recorded stays fully indexed.
        self.close()

    # -- internals -----------------------------------------------------------------------

    def _check_open(self) -> None:
        if self.failure is not None:
            raise self.failure
        if self._closed:
            raise BagError(f'bag {self.path} is closed')

    def _write_rosbag2_record(self) -> None:
        # Once right after opening and again before the summary, as rosbag2's SequentialWriter
        # does; a reader takes the last one.
        serialized = dump_yaml(self.metadata())
        self._mcap.add_metadata('rosbag2', {'serialized_metadata': serialized})
        self._chunk_pos = self._sink.tell()

    def _flush_chunk(self) -> None:
        self._mcap.flush()
        self._chunk_since = None
        self._chunk_pos = self._sink.tell()
        self._check_saved()

    def _age_check(self) -> None:
        pos = self._sink.tell()
        if pos != self._chunk_pos:
            # The mcap writer closed a chunk on size (with this message in it).
            self._chunk_pos = pos
            self._chunk_since = None
            self._check_saved()
        now = time.monotonic()
        if self._chunk_since is None:
            self._chunk_since = now
        elif self._max_age_s is not None and now - self._chunk_since >= self._max_age_s:
            self._flush_chunk()

    # -- a full disk ---------------------------------------------------------------------

    def _check_saved(self) -> None:
        """Called when the file grew: every message given so far is in a whole chunk."""
        if self._sink.tell() != self._saved.pos:
            self._commit()
            chunks = self._saved.chunks
            want = self._reserve_base + RESERVE_PER_CHUNK * chunks
            if want > self._reserved and not self._closed and self._full is None:  # else it is spent
                try:
                    self._grow_reserve(-(-want // _PAGE) * _PAGE)
                except OSError as exc:  # the disk is full, before a message was lost
                    self._fail(exc, self._end)

    def _on_full(self, exc: OSError) -> bool:
        """The disk filled in the middle of a record: give it the reserve's room, so the record
        (a chunk) is whole and nothing given so far is lost; the writer stops after it."""
        if self._reserved == 0 or self._closed:
            return False
        self._release_reserve()
        self._full = exc
        return True

    def _stop_if_full(self, log_time_ns: int | None) -> None:
        """After a write that the reserve finished: close the open chunk in what room is left,
        and stop with everything given so far saved."""
        if self._full is None or self.failure is not None:
            return
        try:
            self._flush_chunk()
        except OSError as exc:
            self._fail(exc, log_time_ns)
        self._commit()
        self._record_failure(self._full, log_time_ns)
        assert self.failure is not None
        raise self.failure

    def _commit(self) -> None:
        stats = self._mcap._Writer__statistics  # type: ignore[attr-defined]  # mcap 1.6 (pinned)
        self._saved = _Saved(self._sink.tell(), self._count,
                             {n: t.message_count for n, t in self._topics.items()},
                             self._start, self._end, copy.deepcopy(stats), stats.chunk_count)

    def _grow_reserve(self, size: int) -> None:
        fd = os.open(self._reserve_path, os.O_WRONLY | os.O_CREAT | os.O_CLOEXEC, 0o600)
        try:
            os.posix_fallocate(fd, 0, size)  # real blocks: a sparse file would reserve nothing
        finally:
            os.close(fd)
        self._reserved = size

    def _release_reserve(self) -> None:
        self._reserve_path.unlink(missing_ok=True)
        self._reserved = 0

    def _record_failure(self, exc: OSError, log_time_ns: int | None) -> None:
        saved = self._saved
        what = exc.strerror or str(exc)
        at = '' if log_time_ns is None else f' at log time {log_time_ns / 1e9:.3f} s'
        self.failure = BagWriteError(
            f'bag {self.path}: {what}{at}; stopped recording, {saved.count} messages saved',
            errno_=exc.errno, at_log_time_ns=log_time_ns, saved_messages=saved.count,
            saved_end_ns=saved.end)

    def _fail(self, exc: OSError, log_time_ns: int | None) -> None:
        """A write failed: cut the file back to its last whole chunk, take no more messages."""
        self._record_failure(exc, log_time_ns)
        try:
            self._sink.truncate(self._saved.pos)
        except OSError:
            pass  # the reader still stops at the half-written chunk
        self._back_to_saved()
        assert self.failure is not None
        raise self.failure

    def _back_to_saved(self) -> None:
        """Counts, and the mcap writer's state, as of the last whole chunk (the rest is lost)."""
        s = self._saved
        self._count, self._start, self._end = s.count, s.start, s.end
        for name, topic in self._topics.items():
            topic.message_count = s.topics.get(name, 0)
        w = self._mcap
        # private state of mcap 1.6's Writer (pinned): the lost chunk's messages and counts go
        w._Writer__chunk_builder.reset()  # type: ignore[attr-defined]
        stats = copy.deepcopy(s.stats)
        # a channel registered inside the lost chunk is still in the summary's channel list
        stats.channel_count = len(w._Writer__channels)  # type: ignore[attr-defined]
        stats.schema_count = len(w._Writer__schemas)  # type: ignore[attr-defined]
        w._Writer__statistics = stats  # type: ignore[attr-defined]

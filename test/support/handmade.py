"""MCAP files written record by record, for chunks no writer would produce (bombs).

Each file: magic, header, one schema and one channel (outside chunks), the given chunk
records, data end, no summary (readers scan it).  CRCs are 0 (not checked).
"""
from __future__ import annotations

import struct
from collections.abc import Iterable, Iterator
from pathlib import Path

MAGIC = b'\x89MCAP0\r\n'
TOPIC = '/joint_states'


def _s(text: str) -> bytes:
    raw = text.encode()
    return struct.pack('<I', len(raw)) + raw


def record(opcode: int, body: bytes) -> bytes:
    return struct.pack('<BQ', opcode, len(body)) + body


def message(seq: int, payload: bytes = b'\0' * 64, channel: int = 1) -> bytes:
    t = 1_700_000_000_000_000_000 + seq * 1000
    return record(0x05, struct.pack('<HIQQ', channel, seq, t, t) + payload)


def chunk_record(compression: str, declared: int, pieces: Iterable[bytes]) -> bytes:
    """A Chunk record: ``pieces`` (already compressed) as its data, ``declared`` as its
    uncompressed size, whatever the data really holds."""
    data = b''.join(pieces)
    t = 1_700_000_000_000_000_000
    body = (struct.pack('<QQQI', t, t + 10**9, declared, 0) + _s(compression)
            + struct.pack('<Q', len(data)) + data)
    return record(0x06, body)


def write_mcap(path: Path, chunks: Iterable[bytes]) -> Path:
    schema = record(0x03, struct.pack('<H', 1) + _s('sensor_msgs/msg/JointState')
                    + _s('ros2msg') + struct.pack('<I', 0))
    channel = record(0x04, struct.pack('<HH', 1, 1) + _s(TOPIC) + _s('cdr')
                     + struct.pack('<I', 0))
    with open(path, 'wb') as f:
        f.write(MAGIC + record(0x01, _s('ros2') + _s('handmade')) + schema + channel)
        for c in chunks:
            f.write(c)
        f.write(record(0x0F, struct.pack('<I', 0)))  # data end
    return path


def zstd_of(raw: Iterator[bytes]) -> bytes:
    import zstandard
    c = zstandard.ZstdCompressor(level=1).compressobj()
    return b''.join([c.compress(r) for r in raw] + [c.flush()])


def lz4_of(raw: Iterator[bytes]) -> bytes:
    import lz4.frame
    c = lz4.frame.LZ4FrameCompressor()
    return b''.join([c.begin()] + [c.compress(r) for r in raw] + [c.flush()])

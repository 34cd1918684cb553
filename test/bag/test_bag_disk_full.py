"""BagWriter on a disk that fills up (ENOSPC), without root: a fake disk of a few KiB.

The fake disk counts the bag's MCAP file and its ``.reserve`` against one capacity: a write
past it writes what fits and raises ENOSPC, as the kernel does; so does a reserve that would
not fit.
"""
from __future__ import annotations

import errno
import os
from pathlib import Path

import pytest
import yaml
from rosbags.rosbag2 import Reader as RbReader

from robot_control.bag import BagReader, BagWriter, reindex
from robot_control.bag import writer as writer_mod
from robot_control.bag.writer import RESERVE_NAME, BagWriteError

JS = 'sensor_msgs/msg/JointState'


class FakeDisk:
    """One capacity for the writer's MCAP file and its reserve."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch, capacity: int) -> None:
        self.capacity, self.bag = capacity, None
        self.frozen = False  # someone else takes every byte that is freed
        real_fallocate = os.posix_fallocate

        def fallocate(fd: int, offset: int, size: int) -> None:
            if self.used(exclude_reserve=True) + size > self.capacity:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            real_fallocate(fd, offset, size)
        monkeypatch.setattr(writer_mod.os, 'posix_fallocate', fallocate)

    def attach(self, bag: BagWriter) -> None:
        self.bag = bag
        bag._sink._os_write = self.write  # type: ignore[attr-defined]

    def used(self, exclude_reserve: bool = False) -> int:
        if self.bag is None:
            return 0
        size = self.bag.mcap_path.stat().st_size if self.bag.mcap_path.exists() else 0
        reserve = self.bag.path / RESERVE_NAME
        return size + (0 if exclude_reserve or not reserve.exists() else reserve.stat().st_size)

    def write(self, fd: int, data: memoryview) -> int:
        free = 0 if self.frozen else self.capacity - self.used()
        if free <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return os.write(fd, data[:free])  # a short write; the next call raises


def payload(i: int) -> bytes:
    # a valid JointState CDR (rosbags decodes it) with incompressible bytes in frame_id
    body = os.urandom(180).hex().encode()
    frame = len(body).to_bytes(4, 'little') + body
    return b'\x00\x01\x00\x00' + i.to_bytes(4, 'little') + b'\x00\x00\x00\x00' + frame + b'\x00' * 16


def fill(bag: BagWriter, limit: int = 100_000) -> tuple[list[bytes], BagWriteError]:
    """Write until the writer stops; every message given to it, the one it stopped at too."""
    sent: list[bytes] = []
    for i in range(limit):
        data = payload(i)
        sent.append(data)
        try:
            bag.write('/s', data, 1_000_000_000 + i * 5_000_000)
        except BagWriteError as exc:
            return sent, exc
    raise AssertionError('the fake disk never filled')


def open_bag(tmp_path: Path, disk: FakeDisk) -> BagWriter:
    bag = BagWriter(tmp_path / 'bag', chunk_size=4000, max_chunk_age_s=None, compression=None)
    disk.attach(bag)
    bag.add_topic('/s', JS)
    return bag


def test_full_disk_stops_loses_nothing_and_finishes_in_the_reserve(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    disk = FakeDisk(monkeypatch, 200 * 1024)
    bag = open_bag(tmp_path, disk)
    sent, exc = fill(bag)
    assert exc.disk_full and 'No space left on device' in str(exc) and '\n' not in str(exc)
    assert exc.at_log_time_ns is not None and 'stopped recording' in str(exc)
    saved = exc.saved_messages
    # the chunk in flight was finished in the reserve's room: the message it stopped at is in it
    assert saved == len(sent) > 100 and bag.message_count == saved
    assert f'{saved} messages saved' in str(exc)
    with pytest.raises(BagWriteError):  # no more messages once stopped
        bag.write('/s', payload(0), 2_000_000_000)
    bag.flush()   # the recorder's timer: harmless
    bag.close()   # the reserve's room takes the summary and metadata.yaml
    assert bag.finalised and not (bag.path / RESERVE_NAME).exists()
    with BagReader(bag.path) as r:
        assert r.indexed is True and r.complete is True
        got = [m.data for m in r.messages()]
    assert got == sent[:saved]  # the first `saved` messages, bytes untouched
    meta = yaml.safe_load((bag.path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['message_count'] == saved
    assert meta['topics_with_message_count'][0]['message_count'] == saved
    with RbReader(bag.path) as rb:
        assert rb.message_count == saved
        assert sum(1 for _ in rb.messages()) == saved
    assert reindex(bag.path)['message_count'] == saved   # nothing else on disk to recover


def test_full_disk_with_no_room_left_leaves_a_prefix_that_reindex_recovers(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    disk = FakeDisk(monkeypatch, 10**9)
    bag = open_bag(tmp_path, disk)
    for i in range(40):
        bag.write('/s', payload(i), 1_000 + i)
    bag.flush()
    disk.frozen = True  # the disk is full, and the reserve's room is taken as soon as it is freed
    sent, exc = fill(bag)
    saved = exc.saved_messages
    assert exc.disk_full and 40 <= saved < len(sent) + 40  # the chunk in flight is lost, no more
    with pytest.raises(BagWriteError) as closing:
        bag.close()
    assert closing.value is exc and not bag.finalised
    with BagReader(bag.path) as r:   # a valid prefix: every whole chunk reads back
        assert r.indexed is False
        got = [m.data for m in r.messages()]
    assert len(got) == saved and got[40:] == sent[:saved - 40]
    disk.frozen = False  # room again
    out = reindex(bag.path)
    assert out['message_count'] == saved and out['topics'] == {'/s': saved}
    with RbReader(bag.path) as rb:
        assert rb.message_count == saved


def test_reserve_that_cannot_grow_stops_before_a_message_is_lost(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    disk = FakeDisk(monkeypatch, 10**9)
    bag = open_bag(tmp_path, disk)
    for i in range(50):
        bag.write('/s', payload(i), 1_000_000_000 + i)
    bag.flush()
    # room for many chunks, but not for the reserve the next chunk asks for
    disk.capacity = disk.used() + 100_000
    monkeypatch.setattr(writer_mod, 'RESERVE_PER_CHUNK', 10**6)
    sent, exc = fill(bag)
    assert exc.disk_full
    # the message that closed the chunk raised, but it is in that chunk: nothing was lost
    assert exc.saved_messages == 50 + len(sent)
    bag.close()
    assert bag.finalised
    with BagReader(bag.path) as r:
        assert r.message_count == exc.saved_messages

"""Bags whose writer died: SIGKILL, truncation at every kind of offset, zero fill, bit rot."""
from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import Reader as RbReader
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState

from robot_control.bag import BagError, BagReader, BagWriter, QosProfile, reindex
from robot_control.bag.writer import RESERVE_NAME

REPO = Path(__file__).resolve().parents[2]
JS = 'sensor_msgs/msg/JointState'


def payload(i: int) -> bytes:
    msg = JointState()
    msg.header.stamp.sec = i
    msg.header.frame_id = 'base'
    msg.name = ['j1', 'j2', 'j3']
    msg.position = [0.1 * i, 0.2 * i, 0.3 * i]
    msg.velocity = [1.0, 2.0, 3.0]
    msg.effort = [float(i), 0.0, -1.0]
    return serialize_message(msg)


def write_bag(path: Path, n: int, seed: int = 3, compression: str | None = 'zstd'
              ) -> list[tuple[str, bytes, int]]:
    rng = random.Random(seed)
    written = []
    with BagWriter(path, chunk_size=1500, max_chunk_age_s=None,
                   compression=compression) as bag:  # type: ignore[arg-type]
        bag.add_topic('/a', JS, QosProfile(depth=1))
        bag.add_topic('/b', JS)
        for i in range(n):
            topic = rng.choice(['/a', '/b'])
            t = 1_000_000 + i * 1000 + rng.randrange(-3000, 3000)  # slightly out of order
            bag.write(topic, payload(i), t)
            written.append((topic, payload(i), t))
    return written


def chunk_layout(mcap: Path) -> list[tuple[int, int, list[tuple[str, bytes, int]]]]:
    """(start, end, messages) of each chunk, from the mcap library's own summary."""
    with open(mcap, 'rb') as fh:
        summary = make_reader(fh).get_summary()
        assert summary is not None
        out = []
        for index in summary.chunk_indexes:
            fh.seek(index.chunk_start_offset + 9)
            chunk = Chunk.read(ReadDataStream(fh))
            msgs = [(summary.channels[r.channel_id].topic, r.data, r.log_time)
                    for r in breakup_chunk(chunk) if isinstance(r, Message)]
            out.append((index.chunk_start_offset,
                        index.chunk_start_offset + index.chunk_length, msgs))
    return out


def in_time_order(messages: list[tuple[str, bytes, int]]) -> list[tuple[str, bytes, int]]:
    return sorted(messages, key=lambda m: m[2])  # stable: ties keep file order


def read_all(path: Path) -> list[tuple[str, bytes, int]]:
    with BagReader(path) as bag:
        return [(m.topic, m.data, m.log_time_ns) for m in bag.messages()]


def test_truncated_at_any_offset_keeps_exactly_the_complete_chunks(tmp_path: Path) -> None:
    write_bag(tmp_path / 'full', 120)
    source = tmp_path / 'full' / 'full_0.mcap'
    data = source.read_bytes()
    layout = chunk_layout(source)
    assert len(layout) >= 6
    first_chunk = layout[0][0]
    cuts = {first_chunk, first_chunk + 5, len(data) - 1, len(data) - 30, len(data) // 2}
    for start, end, _ in layout:
        cuts |= {start + 9, end - 1, end, end + 3}
    rng = random.Random(11)
    cuts |= {rng.randrange(first_chunk, len(data)) for _ in range(10)}
    # Reading is checked at every cut; the (fsync-heavy) repair at a spread subset.
    repair = set(sorted(cuts)[::3]) | {first_chunk, len(data) - 1, layout[1][1], layout[1][1] - 1}
    for cut in sorted(cuts):
        expected = [m for start, end, msgs in layout if end <= cut for m in msgs]
        bag = tmp_path / f'cut{cut}'
        bag.mkdir()
        (bag / 'cut_0.mcap').write_bytes(data[:cut])
        with BagReader(bag) as reader:
            assert not reader.indexed
            assert reader.message_count == len(expected), cut
            assert [(m.topic, m.data, m.log_time_ns) for m in reader.messages()] == \
                in_time_order(expected), cut
        if cut not in repair:
            continue
        summary = reindex(bag)
        assert summary['message_count'] == len(expected)
        assert summary['rewritten'] == ['cut_0.mcap']
        meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
        assert meta['message_count'] == len(expected)
        counts = {t['topic_metadata']['name']: t['message_count']
                  for t in meta['topics_with_message_count']}
        for topic in ('/a', '/b'):
            assert counts.get(topic, 0) == sum(1 for m in expected if m[0] == topic)
        assert (bag / 'cut_0.mcap.orig').read_bytes() == data[:cut]
        with BagReader(bag) as reader:
            assert reader.indexed
            assert [(m.topic, m.data, m.log_time_ns) for m in reader.messages()] == \
                in_time_order(expected)


def test_sigkilled_writer_bag_is_readable_and_reindexed(tmp_path: Path) -> None:
    payload_file = tmp_path / 'payload.bin'
    payload_file.write_bytes(payload(42))
    script = tmp_path / 'child.py'
    script.write_text(f'''
import json, sys, time
from robot_control.bag import BagWriter
data = open({str(payload_file)!r}, 'rb').read()
bag = BagWriter({str(tmp_path / 'killed')!r}, chunk_size=4096, max_chunk_age_s=None,
                custom_data={{'run': 'crash'}})
bag.add_topic('/a', {JS!r})
bag.add_topic('/b', {JS!r})
for i in range(200):
    bag.write('/a' if i % 4 else '/b', data, 1_000 + i)
    if i % 50 == 49:
        bag.flush()
flushed = bag.topic_counts
for i in range(7):  # left in the open chunk: lost by design
    bag.write('/a', data, 5_000 + i)
print(json.dumps(flushed), flush=True)
time.sleep(120)
''')
    env = dict(os.environ, PYTHONPATH=str(REPO))
    child = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, env=env, cwd=tmp_path, text=True)
    try:
        line = child.stdout.readline() if child.stdout else ''
        assert line, child.stderr.read() if child.stderr else 'no output'
        flushed = json.loads(line)
    finally:
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=30)
    assert child.returncode == -signal.SIGKILL
    assert flushed == {'/a': 150, '/b': 50}
    bag = tmp_path / 'killed'
    assert not (bag / 'metadata.yaml').exists()
    assert (bag / RESERVE_NAME).is_file(), 'the killed writer left no disk-full reserve'

    with BagReader(bag) as reader:
        assert not reader.indexed
        assert reader.message_count == 200
        assert {n: t.count for n, t in reader.topics.items()} == flushed
        assert reader.custom_data == {'run': 'crash'}  # from the rosbag2 record of open()
        assert all(m.data == payload(42) for m in reader.messages())
        assert [m.log_time_ns for m in reader.messages()] == list(range(1_000, 1_200))

    summary = reindex(bag)
    assert summary['message_count'] == 200 and summary['topics'] == flushed
    assert summary['originals'] == ['killed_0.mcap.orig']
    assert summary['removed_reserve'] and not (bag / RESERVE_NAME).exists()
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['message_count'] == 200
    assert meta['starting_time']['nanoseconds_since_epoch'] == 1_000
    assert meta['duration']['nanoseconds'] == 199
    assert meta['custom_data'] == {'run': 'crash'} and meta['ros_distro'] == 'jazzy'
    assert {t['topic_metadata']['name']: t['message_count']
            for t in meta['topics_with_message_count']} == flushed
    store = get_typestore(Stores.ROS2_JAZZY)
    with RbReader(bag) as rb:
        assert rb.message_count == 200
        _, _, raw = next(iter(rb.messages()))
        assert list(store.deserialize_cdr(raw, JS).position) == pytest.approx([4.2, 8.4, 12.6])


def test_zero_filled_tail_stops_cleanly(tmp_path: Path) -> None:
    write_bag(tmp_path / 'full', 60)
    source = tmp_path / 'full' / 'full_0.mcap'
    layout = chunk_layout(source)
    start, end, _ = layout[3]
    bag = tmp_path / 'zeros'
    bag.mkdir()
    # A crash on some file systems leaves the end of the file as zeros.
    (bag / 'zeros_0.mcap').write_bytes(source.read_bytes()[:end] + bytes(8192))
    expected = [m for _, e, msgs in layout if e <= end for m in msgs]
    with BagReader(bag) as reader:
        assert reader.message_count == len(expected)
        assert any('zero-filled' in w for w in reader.warnings)
    assert read_all(bag) == in_time_order(expected)


@pytest.mark.parametrize('compression', ['zstd', None])
def test_corrupt_chunk_is_skipped_and_later_chunks_kept(tmp_path: Path,
                                                        compression: str | None) -> None:
    # Uncompressed, only the chunk CRC reveals the flipped bits.  The chunk's record length
    # still adds up, so the walk skips it and keeps the complete chunks after it: a bad chunk
    # costs only its own messages.
    write_bag(tmp_path / 'full', 60, compression=compression)
    source = tmp_path / 'full' / 'full_0.mcap'
    layout = chunk_layout(source)
    data = bytearray(source.read_bytes()[:layout[4][1]])  # truncated: no summary
    start, end, _ = layout[2]
    data[end - 20] ^= 0xFF  # flip bits inside chunk 2's compressed payload
    bag = tmp_path / 'rot'
    bag.mkdir()
    (bag / 'rot_0.mcap').write_bytes(bytes(data))
    expected = [m for i in (0, 1, 3, 4) for m in layout[i][2]]
    with BagReader(bag) as reader:
        assert reader.message_count == len(expected)
        assert reader.unreadable_chunks == 1
        assert reader.lost_messages == len(layout[2][2]) and not reader.lost_unknown
        assert any(f'chunk at byte {start} is unreadable' in w for w in reader.warnings)
    assert read_all(bag) == in_time_order(expected)


def test_reindex_of_finished_bag_reproduces_its_metadata(tmp_path: Path) -> None:
    write_bag(tmp_path / 'ok', 50)
    before = (tmp_path / 'ok' / 'metadata.yaml').read_text()
    mcap_before = (tmp_path / 'ok' / 'ok_0.mcap').read_bytes()
    (tmp_path / 'ok' / 'metadata.yaml').unlink()
    summary = reindex(tmp_path / 'ok')
    assert summary['rewritten'] == [] and summary['originals'] == []
    assert (tmp_path / 'ok' / 'ok_0.mcap').read_bytes() == mcap_before
    assert yaml.safe_load((tmp_path / 'ok' / 'metadata.yaml').read_text()) == \
        yaml.safe_load(before)


def test_reindex_without_keeping_original(tmp_path: Path) -> None:
    write_bag(tmp_path / 'full', 40)
    source = tmp_path / 'full' / 'full_0.mcap'
    cut = chunk_layout(source)[2][1]
    bag = tmp_path / 'nokeep'
    bag.mkdir()
    shutil.copyfile(source, bag / 'nokeep_0.mcap')
    with open(bag / 'nokeep_0.mcap', 'r+b') as fh:
        fh.truncate(cut)
    summary = reindex(bag / 'nokeep_0.mcap', keep_original=False)
    assert summary['originals'] == [] and summary['rewritten'] == ['nokeep_0.mcap']
    assert sorted(p.name for p in bag.iterdir()) == ['metadata.yaml', 'nokeep_0.mcap']
    with open(bag / 'nokeep_0.mcap', 'rb') as fh:
        reader = make_reader(fh, validate_crcs=True)
        stats = reader.get_summary().statistics  # type: ignore[union-attr]
        assert stats is not None and stats.message_count == summary['message_count'] > 0


def test_reading_truncated_bag_prints_no_traceback(tmp_path: Path,
                                                   capfd: pytest.CaptureFixture[str]) -> None:
    write_bag(tmp_path / 'full', 30)
    data = (tmp_path / 'full' / 'full_0.mcap').read_bytes()
    bag = tmp_path / 't'
    bag.mkdir()
    (bag / 't_0.mcap').write_bytes(data[: len(data) * 2 // 3])
    list(BagReader(bag).messages())
    out, err = capfd.readouterr()
    assert 'Traceback' not in out + err


def test_reindex_refuses_a_bag_still_being_written(tmp_path: Path) -> None:
    bag = BagWriter(tmp_path / 'live', max_chunk_age_s=None)
    try:
        bag.add_topic('/a', JS)
        bag.write('/a', payload(1), 1)
        bag.flush()
        with pytest.raises(BagError, match='still being recorded'):
            reindex(tmp_path / 'live')
        assert not (tmp_path / 'live' / 'metadata.yaml').exists()
    finally:
        bag.close()
    assert reindex(tmp_path / 'live')['message_count'] == 1

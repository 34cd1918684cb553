"""The hostile-bag corpus, built in a temporary directory from a real bag of our writer.

Run as a script to look at it by hand: ``python test/hostile/corpus.py DIR``.

* ``clean``: a small robot_control run (states, commands, tracking errors), several chunks;
* ``traversal_rel``, ``traversal_abs``, ``traversal_symlink``: metadata.yaml (or a symlink
  in the bag) names ``victim/victim.mcap``, a bag file outside the bag directory;
* ``bomb``: the clean bag with a billion-laughs alias bomb as metadata.yaml;
* ``flipped``: the clean bag with one bit flipped in the middle of one data chunk;
* ``truncated``: the clean bag cut in the middle of a chunk (a killed writer).

Ground truth comes from the ``mcap`` library and ``rosbags``, not from our reader.
"""
from __future__ import annotations

import io
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk

T0 = 1_700_000_000_000_000_000
STEPS = 300
PERIOD_NS = 5_000_000
JOINTS = ['joint1', 'joint2']
STATE, COMMAND, ERROR = '/joint_states', '/effort_controller/commands', \
    '/computed_torque_controller/tracking_error'

# Billion laughs inside real rosbag2 keys: eight levels of nine aliases, 9**8 (43 M) strings
# once expanded, a few hundred bytes as text.  ``storage_identifier`` is read (and, when it
# is not 'mcap', quoted in an error) by every bag command.
BOMB = ('rosbag2_bagfile_information:\n  version: 9\n'
        '  a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]\n'
        + ''.join(f'  {n}: &{n} [*{p},*{p},*{p},*{p},*{p},*{p},*{p},*{p},*{p}]\n'
                  for p, n in zip('abcdefg', 'bcdefgh', strict=True))
        + '  storage_identifier: *h\n  relative_file_paths: [clean_0.mcap]\n')


@dataclass(frozen=True)
class Corpus:
    root: Path
    clean: Path
    victim: Path            # the file outside every bag that nothing may touch
    victim_bytes: bytes
    traversal_rel: Path
    traversal_abs: Path
    traversal_symlink: Path
    bomb: Path
    flipped: Path
    flipped_lost: int       # messages in the flipped chunk (mcap library, clean file)
    truncated: Path
    total: int              # messages in the clean bag (rosbags)


def write_run(path: Path, steps: int = STEPS) -> int:
    """A lockstep-like run with our writer (CDR from rosbags' type store); message count."""
    from rosbags.typesys import Stores, get_typestore

    from robot_control.bag import BagWriter
    from robot_control.core.pairing import stamp_label
    store = get_typestore(Stores.ROS2_JAZZY)
    ty = store.types
    js_t, arr_t = 'sensor_msgs/msg/JointState', 'std_msgs/msg/Float64MultiArray'
    import numpy as np
    with BagWriter(path, chunk_size=4096, max_chunk_age_s=None) as bag:
        for topic, type_name in ((STATE, js_t), (COMMAND, arr_t), (ERROR, js_t)):
            bag.add_topic(topic, type_name)
        for k in range(steps):
            ns = k * PERIOD_NS
            stamp = ty['builtin_interfaces/msg/Time'](sec=ns // 10**9, nanosec=ns % 10**9)
            header = ty['std_msgs/msg/Header'](stamp=stamp, frame_id='')
            q = np.array([0.01 * k, -0.02 * k])
            state = ty[js_t](header=header, name=JOINTS, position=q, velocity=q * 0.5,
                             effort=np.zeros(2))
            error = ty[js_t](header=header, name=JOINTS, position=np.array([1e-3, -2e-3]),
                             velocity=np.zeros(2), effort=np.array([10.0 + k % 7, -5.0]))
            dim = ty['std_msgs/msg/MultiArrayDimension'](label=stamp_label(ns), size=2,
                                                         stride=2)
            layout = ty['std_msgs/msg/MultiArrayLayout'](dim=[dim], data_offset=0)
            command = ty[arr_t](layout=layout, data=np.array([10.0 + k % 7, -5.0]))
            t = T0 + ns
            bag.write(STATE, bytes(store.serialize_cdr(state, js_t)), t)
            bag.write(ERROR, bytes(store.serialize_cdr(error, js_t)), t + 200_000)
            bag.write(COMMAND, bytes(store.serialize_cdr(command, arr_t)), t + 300_000)
    return 3 * steps


def rosbags_count(path: Path) -> int:
    """Messages rosbags reads from a bag (raises where rosbags refuses it)."""
    from rosbags.rosbag2 import Reader
    with Reader(path) as reader:
        return sum(1 for _ in reader.messages())


def chunks(mcap: Path) -> list[tuple[int, int, int]]:
    """(start offset, length, message count) per chunk, read by the mcap library."""
    with open(mcap, 'rb') as fh:
        summary = make_reader(fh).get_summary()
        assert summary is not None and summary.chunk_indexes
        out = []
        for index in summary.chunk_indexes:
            fh.seek(index.chunk_start_offset + 9)  # past opcode and record length
            chunk = Chunk.read(ReadDataStream(fh))
            n = sum(isinstance(r, Message) for r in breakup_chunk(chunk, validate_crc=True))
            out.append((index.chunk_start_offset, index.chunk_length, n))
    return out


def chunk_readable(data: bytes, start: int) -> bool:
    """Does the mcap library read the chunk record at ``start`` of ``data`` (CRC checked)?"""
    try:
        breakup_chunk(Chunk.read(ReadDataStream(io.BytesIO(data[start + 9:]))),
                      validate_crc=True)
    except Exception:
        return False
    return True


def _copy_bag(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def _list_in_metadata(bag: Path, listed: str) -> None:
    """metadata.yaml of ``bag`` (a copy of the clean bag) lists ``listed`` as its file."""
    meta = bag / 'metadata.yaml'
    text = meta.read_text()
    assert 'clean_0.mcap' in text
    meta.write_text(text.replace('clean_0.mcap', listed))


def build(root: Path) -> Corpus:
    """Make every bad bag under ``root`` (an empty directory)."""
    root.mkdir(parents=True, exist_ok=True)
    clean = root / 'clean'
    write_run(clean)
    total = rosbags_count(clean)
    mcap = clean / 'clean_0.mcap'

    victim_dir = root / 'victim'
    victim_dir.mkdir()
    victim = victim_dir / 'victim.mcap'
    shutil.copyfile(mcap, victim)          # a real bag file whose summary we will strip
    data = victim.read_bytes()[:len(victim.read_bytes()) * 2 // 3]
    victim.write_bytes(data)               # truncated: exactly what reindex would rewrite

    rel = _copy_bag(clean, root / 'traversal_rel')
    _list_in_metadata(rel, '../victim/victim.mcap')
    (rel / 'clean_0.mcap').rename(rel / 'victim.mcap')  # the basename exists inside, too
    absolute = _copy_bag(clean, root / 'traversal_abs')
    _list_in_metadata(absolute, str(victim))
    (absolute / 'clean_0.mcap').unlink()
    link = _copy_bag(clean, root / 'traversal_symlink')
    (link / 'clean_0.mcap').unlink()
    (link / 'clean_0.mcap').symlink_to(victim)

    bomb = _copy_bag(clean, root / 'bomb')
    (bomb / 'metadata.yaml').write_text(BOMB)

    flipped = _copy_bag(clean, root / 'flipped')
    layout = chunks(mcap)
    assert len(layout) >= 4, layout
    start, length, lost = layout[len(layout) // 2]
    fmcap = flipped / 'clean_0.mcap'
    raw = bytearray(fmcap.read_bytes())
    raw[start + length // 2] ^= 0x10       # inside the chunk's compressed records
    assert not chunk_readable(bytes(raw), start)  # some flips decode to the same bytes
    fmcap.write_bytes(bytes(raw))

    truncated = _copy_bag(clean, root / 'truncated')
    s, n, _ = layout[-2]
    (truncated / 'clean_0.mcap').write_bytes(mcap.read_bytes()[:s + n // 2])
    (truncated / 'metadata.yaml').unlink()  # a killed writer leaves none
    return Corpus(root, clean, victim, victim.read_bytes(), rel, absolute, link, bomb,
                  flipped, lost, truncated, total)


if __name__ == '__main__':
    corpus = build(Path(sys.argv[1]))
    for name, value in vars(corpus).items():
        if name != 'victim_bytes':
            print(f'{name}: {value}')

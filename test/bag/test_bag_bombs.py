"""Decompression bombs: a chunk is decompressed in bounded pieces, never past
min(cap, declared size) + 1 bytes; one whose output exceeds what it declares is corrupt.

Each bag is run through ``robot-control bag info`` (and reindex) in its own process, which
reports its peak RSS (VmHWM): it must stay under the bound docs/bags.md states."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from support.handmade import chunk_record, lz4_of, message, write_mcap, zstd_of

from robot_control.bag.reader import MEMORY_BOUND_BYTES

MIB = 1 << 20
RUN = '''
import argparse, json, sys
from robot_control.cli.bag import main
code = main(argparse.Namespace(verb=sys.argv[1], bag=sys.argv[2], rest=[]))
# VmHWM: this program's own peak (getrusage's ru_maxrss keeps the peak of the process that
# forked it, a big pytest worker, across the exec)
hwm = next(int(ln.split()[1]) for ln in open("/proc/self/status") if ln.startswith("VmHWM:"))
print(json.dumps({"code": code, "rss": hwm * 1024}))
'''


def _zeros(total: int):
    block = b'\0' * MIB
    for _ in range(total // MIB):
        yield block


def _messages(total: int):
    block = message(0) * (MIB // len(message(0)))
    for _ in range(total // len(block)):
        yield block


def zstd_zeros_bag(root: Path, declared: int, holds: int) -> Path:
    bag = root / f'zstd_{declared}'
    bag.mkdir()
    write_mcap(bag / 'bag_0.mcap', [chunk_record('zstd', declared, [zstd_of(_zeros(holds))])])
    return bag


def lz4_messages_bag(root: Path, declared: int, holds: int) -> Path:
    bag = root / 'lz4'
    bag.mkdir()
    write_mcap(bag / 'bag_0.mcap', [chunk_record('lz4', declared, [lz4_of(_messages(holds))])])
    return bag


def run(verb: str, bag: Path) -> tuple[dict, str, float]:
    t0 = time.monotonic()
    done = subprocess.run([sys.executable, '-c', RUN, verb, str(bag)], capture_output=True,
                          text=True, timeout=60, env=os.environ.copy())
    elapsed = time.monotonic() - t0
    assert 'Traceback' not in done.stderr, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1]), done.stderr, elapsed


@pytest.mark.parametrize('verb', ['info', 'reindex'])
@pytest.mark.parametrize('kind', ['zstd_1gib_declared', 'zstd_declares_less', 'lz4_64b'])
def test_bomb_is_corrupt_fast_and_small(tmp_path: Path, kind: str, verb: str) -> None:
    if kind == 'zstd_1gib_declared':   # declares 1 GiB of zeros and holds them
        bag = zstd_zeros_bag(tmp_path, 1 << 30, 1 << 30)
    elif kind == 'zstd_declares_less':  # declares 30 MiB (under the cap), holds 1 GiB of zeros
        bag = zstd_zeros_bag(tmp_path, 30 * MIB, 1 << 30)
    else:                               # declares 64 B, holds 512 MiB of messages
        bag = lz4_messages_bag(tmp_path, 64, 512 * MIB)
    assert (bag / 'bag_0.mcap').stat().st_size < 5 * MIB
    out, err, elapsed = run(verb, bag)
    assert elapsed < 5.0, elapsed
    assert out['rss'] < MEMORY_BOUND_BYTES, out['rss']
    if verb == 'info':
        assert out['code'] == 1, (out, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and 'unreadable' in lines[0], err
    else:  # the bomb chunk is dropped: nothing of it is kept
        assert out['code'] == 0, (out, err)
        assert (bag / 'metadata.yaml').is_file()
        assert 'message_count: 0' in (bag / 'metadata.yaml').read_text()

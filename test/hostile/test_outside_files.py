"""Nothing outside the bag is written or waited on: reindex creates its files O_EXCL in the
bag (mkstemp, never through a planted symlink), and only regular files are read, with a size
cap (no FIFO, device or /dev/zero), including report's run/*.json and run/overrides.yaml."""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
from support.corpus import Corpus
from test_hostile_cli import one_short_line, robot_control

from robot_control.bag import reindex


def outside(tmp_path: Path) -> Path:
    (tmp_path / 'outside').mkdir()
    return tmp_path / 'outside' / 'x'


def truncated_file(corpus: Corpus) -> Path:
    (mcap,) = corpus.truncated.glob('*.mcap')
    return mcap


def test_orig_symlink_is_not_written_through(corpus: Corpus, tmp_path: Path) -> None:
    victim = outside(tmp_path)
    mcap = truncated_file(corpus)
    os.symlink(victim, mcap.with_name(mcap.name + '.orig'))
    done = robot_control('bag', 'reindex', str(corpus.truncated), cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-500:]
    assert not os.path.lexists(victim)
    assert mcap.with_name(mcap.name + '.orig.1').is_file()


def test_planted_metadata_tmp_symlink(corpus: Corpus, tmp_path: Path) -> None:
    victim = outside(tmp_path)
    os.symlink(victim, corpus.truncated / f'.metadata.yaml.{os.getpid()}.tmp')
    os.symlink(victim, corpus.truncated / f'.{truncated_file(corpus).name}.reindex.tmp')
    out = reindex(corpus.truncated)
    assert out['message_count'] > 0
    assert not os.path.lexists(victim)


@pytest.mark.parametrize('where', ['listed', 'only_file', 'given', 'symlink'])
def test_fifo_named_like_a_bag_file_never_hangs(corpus: Corpus, tmp_path: Path,
                                                 where: str) -> None:
    bag = shutil.copytree(corpus.clean, tmp_path / 'fifo')
    (mcap,) = bag.glob('*.mcap')
    mcap.unlink()
    if where == 'only_file':
        (bag / 'metadata.yaml').unlink()
    if where == 'symlink':  # a symlink inside the bag to a FIFO inside the bag
        os.mkfifo(bag / 'pipe')
        os.symlink('pipe', mcap)
    else:
        os.mkfifo(mcap)
    for verb in ('reindex', 'info'):
        done = robot_control('bag', verb, str(mcap if where == 'given' else bag),
                             cwd=tmp_path)  # a hang is a TimeoutExpired here
        assert done.returncode != 0, done.stdout
        one_short_line(done)


@pytest.mark.parametrize('plant', ['dev_zero_json', 'fifo_overrides', 'dev_zero_overrides',
                                   'fifo_json', 'huge_json'])
def test_report_refuses_run_files_that_are_not_small_regular_files(
        corpus: Corpus, tmp_path: Path, plant: str) -> None:
    bag = shutil.copytree(corpus.clean, tmp_path / 'run_bag')
    run = bag / 'run'
    run.mkdir()
    name = 'overrides.yaml' if 'overrides' in plant else 'trajectory_publisher.json'
    if plant.startswith('dev_zero'):
        os.symlink('/dev/zero', run / name)
    elif plant.startswith('fifo'):
        os.mkfifo(run / name)
    else:
        (run / name).write_bytes(b'{"a": "' + b'x' * (8 << 20) + b'"}')
    done = robot_control('report', str(bag), '--out', str(tmp_path / 'out'), cwd=tmp_path)
    assert done.returncode != 0, done.stdout[-500:]
    line = one_short_line(done)
    assert 'MemoryError' not in line and 'refusing' in line, line

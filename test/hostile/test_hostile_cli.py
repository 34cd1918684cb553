"""The hostile corpus through the user's commands (own processes: real exit codes and
stderr): refused bags give exit 2 and one short line, and touch nothing outside the bag."""
from __future__ import annotations

import os
import random
import subprocess
import sys
from pathlib import Path

import pytest
from support.corpus import BOMB, Corpus

from robot_control.bag.reader import MESSAGE_MAX_CHARS

REPO = Path(__file__).resolve().parents[2]
REFUSED = ('traversal_rel', 'traversal_abs', 'traversal_symlink', 'bomb')
PREFIX_MAX = 40  # 'robot-control bag reindex: ' and the like, before the capped message


def robot_control(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = os.environ.copy()
    # `bag play` checks for a private loopback domain first; nothing here reaches DDS.
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_DOMAIN_ID=str(random.randint(120, 230)))
    return subprocess.run([sys.executable, '-m', 'robot_control.cli.main', *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120, env=env)


def one_short_line(done: subprocess.CompletedProcess) -> str:
    assert 'Traceback' not in done.stderr + done.stdout, done.stderr[-2000:]
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr[-2000:]
    assert len(lines[0]) <= MESSAGE_MAX_CHARS + PREFIX_MAX, len(lines[0])
    return lines[0]


def command(verb: str, bag: Path, out: Path) -> list[str]:
    if verb == 'report':
        return ['report', str(bag), '--out', str(out)]
    return ['bag', verb, str(bag)]


@pytest.mark.parametrize('verb', ['info', 'reindex', 'play', 'report'])
@pytest.mark.parametrize('kind', REFUSED)
def test_hostile_bag_is_refused_with_exit_2(corpus: Corpus, tmp_path: Path, kind: str,
                                            verb: str) -> None:
    bag = getattr(corpus, kind)
    listing = sorted(p.name for p in corpus.victim.parent.iterdir())
    done = robot_control(*command(verb, bag, tmp_path / 'out'), cwd=tmp_path)
    assert done.returncode == 2, (done.stdout, done.stderr[-500:])
    line = one_short_line(done)
    assert ('aliases' if kind == 'bomb' else 'refusing') in line, line
    assert corpus.victim.read_bytes() == corpus.victim_bytes
    assert sorted(p.name for p in corpus.victim.parent.iterdir()) == listing  # no .orig
    if kind == 'bomb':
        assert (bag / 'metadata.yaml').read_text() == BOMB


def test_flipped_bit_info_reindex_report(corpus: Corpus, tmp_path: Path) -> None:
    """info says what is lost (exit 1, one line); report says what it skipped; reindex
    salvages the rest, which rosbags then reads in full."""
    readable = corpus.total - corpus.flipped_lost
    info = robot_control('bag', 'info', str(corpus.flipped), cwd=tmp_path)
    assert info.returncode == 1
    line = one_short_line(info)
    assert f'{corpus.flipped_lost} messages lost' in line, line
    assert f'Messages:          {readable}\n' in info.stdout

    quick = robot_control('bag', 'info', str(corpus.flipped), '--quick', cwd=tmp_path)
    assert quick.returncode == 0 and 'Chunk CRCs:        not verified' in quick.stdout

    report = robot_control('report', str(corpus.flipped), '--out', str(tmp_path / 'r'),
                           cwd=tmp_path)
    assert report.returncode == 0, report.stderr
    assert f'skipped {corpus.flipped_lost} messages in 1 unreadable chunk' in report.stderr
    assert f'skipped: {corpus.flipped_lost} messages' in report.stdout
    assert 'Traceback' not in report.stderr

    done = robot_control('bag', 'reindex', str(corpus.flipped), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert 'every file already had a valid summary' not in done.stdout
    assert f'{corpus.flipped_lost} messages lost, {readable} kept' in done.stdout
    assert (corpus.flipped / 'clean_0.mcap.orig').exists()
    from support.corpus import rosbags_count
    assert rosbags_count(corpus.flipped) == readable
    again = robot_control('bag', 'info', str(corpus.flipped), cwd=tmp_path)
    assert again.returncode == 0 and 'Warning' not in again.stdout, again.stdout


def test_truncated_bag_is_reported_and_repaired(corpus: Corpus, tmp_path: Path) -> None:
    from support.corpus import chunks, rosbags_count
    complete = sum(n for _, _, n in chunks(corpus.clean / 'clean_0.mcap')[:-2])
    info = robot_control('bag', 'info', str(corpus.truncated), cwd=tmp_path)
    assert info.returncode == 0 and 'bag not finalized' in info.stdout
    assert f'Messages:          {complete}\n' in info.stdout
    done = robot_control('bag', 'reindex', str(corpus.truncated), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert rosbags_count(corpus.truncated) == complete

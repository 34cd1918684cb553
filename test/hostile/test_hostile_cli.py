"""The hostile corpus through the user's commands (own processes: real exit codes and
stderr): refused bags give exit 2 and one short line, and touch nothing outside the bag."""
from __future__ import annotations

import os
import random
import subprocess
import sys
from pathlib import Path

import pytest

from hostile.corpus import BOMB, Corpus

REPO = Path(__file__).resolve().parents[2]
REFUSED = ('traversal_rel', 'traversal_abs', 'traversal_symlink', 'bomb')
PREFIX_MAX = 40  # 'robot-control bag reindex: ' and the like, before the capped message


def robot_control(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = os.environ.copy()
    # `bag play` checks for a private loopback domain first; nothing here reaches DDS.
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_DOMAIN_ID=str(random.randint(120, 230)))
    return subprocess.run([sys.executable, '-m', 'robot_control.cli', *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120, env=env)


def one_short_line(done: subprocess.CompletedProcess) -> str:
    assert 'Traceback' not in done.stderr + done.stdout, done.stderr[-2000:]
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr[-2000:]
    assert len(lines[0]) <= 300 + PREFIX_MAX, len(lines[0])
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

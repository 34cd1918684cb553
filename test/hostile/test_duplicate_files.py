"""A bag lists each file once: metadata.yaml naming a file twice is refused in one line
by every bag tool (it was counted twice by info, played twice, reindexed doubled)."""
from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from support.corpus import Corpus
from test_hostile_cli import one_short_line, robot_control

from robot_control.bag import BagError, BagReader


def doubled(corpus: Corpus, root: Path, second: str = 'clean_0.mcap') -> Path:
    bag = shutil.copytree(corpus.clean, root / 'doubled')
    meta = bag / 'metadata.yaml'
    lines = meta.read_text().splitlines(keepends=True)
    at = [i for i, line in enumerate(lines) if line.strip() == '- clean_0.mcap']
    assert len(at) == 1, lines
    lines.insert(at[0] + 1, lines[at[0]].replace('clean_0.mcap', second))
    meta.write_text(''.join(lines))
    return bag


@pytest.mark.parametrize('second', ['clean_0.mcap', './clean_0.mcap'])
def test_reader_refuses_a_file_listed_twice(corpus: Corpus, tmp_path: Path,
                                            second: str) -> None:
    bag = doubled(corpus, tmp_path, second)
    with pytest.raises(BagError, match='twice'):
        BagReader(bag)


@pytest.mark.parametrize('verb', ['info', 'reindex', 'play', 'report'])
def test_tools_refuse_a_file_listed_twice(corpus: Corpus, tmp_path: Path, verb: str) -> None:
    bag = doubled(corpus, tmp_path)
    before = (bag / 'metadata.yaml').read_bytes()
    args = ['report', str(bag), '--out', str(tmp_path / 'out')] if verb == 'report' \
        else ['bag', verb, str(bag)]
    done = robot_control(*args, cwd=tmp_path)
    assert done.returncode == 1, (done.stdout, done.stderr[-500:])
    assert 'twice' in one_short_line(done)
    assert str(corpus.total * 2) not in done.stdout
    assert (bag / 'metadata.yaml').read_bytes() == before

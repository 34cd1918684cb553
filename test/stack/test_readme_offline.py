"""The README's offline studies (the commands block's `robot-control study` lines), run as
written from a scratch folder that looks like a clone: in a file of their own, so that they run
beside the block's stack and bag commands (test_readme.py) on another worker."""
from __future__ import annotations

from pathlib import Path

import pytest
from support.readme import commands_block, make_clone, run_lines


@pytest.fixture
def clone(tmp_path: Path) -> Path:
    return make_clone(tmp_path)


def test_the_offline_studies_run_as_written(clone: Path) -> None:
    offline, _ = commands_block()
    assert len(offline) == 2, offline
    run_lines(offline, clone)
    assert list((clone / 'out' / 'study').glob('*.png'))
    assert list((clone / 'out' / 'robustness').glob('*.png'))

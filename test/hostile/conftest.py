"""The hostile corpus (corpus.py), built by code for each test, never committed."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # test/: the hostile package

from hostile.corpus import Corpus, build  # noqa: E402


@pytest.fixture
def corpus(tmp_path: Path) -> Corpus:
    """A fresh corpus per test: reindex rewrites files, and a regression must not leak."""
    return build(tmp_path / 'corpus')

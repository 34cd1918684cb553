"""Tiers and shared fixtures for the whole suite.

Markers (registered in setup.cfg): ``stack`` starts processes (every test under test/stack/
gets it here), ``slow`` runs over 10 s, ``root`` needs root (network namespaces).
``pytest -m "not stack"`` is the fast tier; plain ``pytest`` runs everything.
"""
from __future__ import annotations

from pathlib import Path

import pytest
from support.corpus import Corpus, build

STACK_DIR = Path(__file__).resolve().parent / 'stack'


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if STACK_DIR in Path(str(item.fspath)).resolve().parents:
            item.add_marker(pytest.mark.stack)


@pytest.fixture
def corpus(tmp_path: Path) -> Corpus:
    """A fresh hostile bag corpus per test: reindex rewrites files, and a regression must not leak."""
    return build(tmp_path / 'corpus')

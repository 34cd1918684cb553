"""Tiers, the run order and shared fixtures for the whole suite.

Markers (registered in setup.cfg): ``stack`` starts processes (every test under test/stack/
gets it here), ``slow`` runs over 10 s (from test/durations.json), ``root`` needs root
(network namespaces). ``pytest -m "not stack"`` is the fast tier; plain ``pytest`` runs all.

Order: the workers take whole files (``--dist loadfile``), longest first by the seconds in
test/durations.json, so that no worker ends the run alone on a long file. ``pytest
--store-durations`` rewrites that file from the run it ends (docs/testing.md).
"""
from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import pytest
from support.corpus import Corpus, build

HERE = Path(__file__).resolve().parent
STACK_DIR = HERE / 'stack'
DURATIONS = HERE / 'durations.json'
SLOW_S = 10.0          # the `slow` marker: a test that took longer in the stored run
UNKNOWN_FILE_S = 5.0   # a file the stored run did not have: about a stack test file's mean
KEEP_S = 0.2           # tests that took less are left out of the stored file


def _durations() -> dict[str, float]:
    try:
        return {str(k): float(v) for k, v in json.loads(DURATIONS.read_text()).items()}
    except (OSError, ValueError, AttributeError):
        return {}


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption('--store-durations', action='store_true',
                     help=f'write each test\'s seconds (setup + call + teardown) to {DURATIONS.name}')


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    seconds = _durations()
    per_file: dict[str, float] = defaultdict(float)
    for item in items:
        path = item.nodeid.split('::', 1)[0]
        per_file[path] += seconds.get(item.nodeid, 0.0)
        if STACK_DIR in Path(str(item.fspath)).resolve().parents:
            item.add_marker(pytest.mark.stack)
        if seconds.get(item.nodeid, 0.0) > SLOW_S:
            item.add_marker(pytest.mark.slow)
    first = {}
    for i, item in enumerate(items):
        first.setdefault(item.nodeid.split('::', 1)[0], i)

    def key(item: pytest.Item) -> tuple[float, int]:
        path = item.nodeid.split('::', 1)[0]
        return -(per_file[path] or UNKNOWN_FILE_S), first[path]
    items.sort(key=key)   # stable: a file's tests keep their order


_measured: dict[str, float] = defaultdict(float)


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    _measured[report.nodeid] += report.duration


def pytest_sessionfinish(session: pytest.Session) -> None:
    if not session.config.getoption('store_durations') or hasattr(session.config, 'workerinput'):
        return   # xdist: the controller stores, from every worker's reports
    kept = {k: round(v, 1) for k, v in sorted(_measured.items()) if v >= KEEP_S}
    DURATIONS.write_text(json.dumps(kept, indent=0, sort_keys=True) + '\n')


@pytest.fixture
def corpus(tmp_path: Path) -> Corpus:
    """A fresh hostile bag corpus per test: reindex rewrites files, and a regression must not leak."""
    return build(tmp_path / 'corpus')

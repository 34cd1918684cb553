"""Fixtures for the stack tests: node processes (`launch`) and the test's own rclpy node (`ros`).

The helpers behind them, and the session's private loopback domain, are in test/support/stack.py.
"""
from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from support.stack import DOMAIN_ID, Launcher, TestNode, harness, shutdown


@pytest.fixture(scope='session', autouse=True)
def ros_domain() -> Iterator[int]:
    """The session's domain id; released when the session ends."""
    yield DOMAIN_ID
    shutdown()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Iterator[None]:
    """A failed test that started nodes through ``launch`` shows their log tails with its failure."""
    outcome = yield
    report = outcome.get_result()  # type: ignore[attr-defined]
    if report.when != 'call' or not report.failed:
        return
    for name in ('launch', 'module_launch'):
        launcher = getattr(item, 'funcargs', {}).get(name)
        if launcher is not None and launcher.procs:
            report.sections.append((f'node logs ({name})', launcher.log_report()))


@pytest.fixture
def launch(tmp_path: Path) -> Iterator[Launcher]:
    """Nodes as subprocesses, their output in log files, bounded waits on their logs; every
    process is killed at teardown."""
    launcher = Launcher(tmp_path / 'logs')
    try:
        yield launcher
    finally:
        launcher.close()


@pytest.fixture(scope='module')
def module_launch(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Launcher]:
    launcher = Launcher(tmp_path_factory.mktemp('logs'))
    try:
        yield launcher
    finally:
        launcher.close()


@pytest.fixture
def ros() -> Iterator[TestNode]:
    """A fresh node in the test process; destroyed (with all its endpoints) at teardown."""
    node = harness().node()
    try:
        yield node
    finally:
        node.destroy()


@pytest.fixture(scope='module')
def module_ros() -> Iterator[TestNode]:
    node = harness().node('stack_test_mod')
    try:
        yield node
    finally:
        node.destroy()

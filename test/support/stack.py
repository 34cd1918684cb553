"""Helpers for tests that run the stack's nodes as real processes over DDS (fixtures: test/stack/conftest.py).

Loopback only, on a private domain: at import time (before anything can ``rclpy.init``) this
module takes a domain id for the whole test session from ``ros_env.allocate_domain_id()``,
puts that domain's DDS settings into ``os.environ`` of the test process, and gives every child
process the full ``ros_environment(DOMAIN_ID)``. The id is released at session end.

* :class:`NodeProcess` / the ``launch`` fixture: a node as a subprocess, its log in a file.
* :class:`RosHarness` / the ``ros`` fixture: one rclpy context for the session, and a fresh
  test node per test.

The pieces are the public ones of :mod:`robot_control.testing`, bound here to the session's
domain, the repo's working directory and the lecture's params file. See docs/testing.md.
"""
from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from robot_control import testing
from robot_control.ros import env as ros_env
from robot_control.testing import START_TIMEOUT, Collector, NodeProcess, TestNode, wait_until

__all__ = ['REPO', 'CONFIG', 'CONTROLLER', 'PLANT', 'TRAJECTORY', 'RECORDER', 'START_TIMEOUT', 'DOMAIN_ID',
           'CHILD_ENV', 'wait_until', 'NodeProcess', 'Launcher', 'Collector', 'TestNode', 'RosHarness',
           'harness',
           'write_yaml', 'params_override', 'bag_messages', 'class_rig', 'runner_children', 'shutdown']

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / 'config' / 'lecture_2r.yaml'

CONTROLLER = 'robot_control.nodes.computed_torque_controller'
PLANT = 'sim_bridge.sim_plant'
TRAJECTORY = 'robot_control.nodes.trajectory_publisher'
RECORDER = 'robot_control.nodes.bag_recorder'

# --- the session's private, loopback-only domain (set before any rclpy.init) -----------------
DOMAIN_ID = ros_env.allocate_domain_id()
CHILD_ENV = testing.process_environment(DOMAIN_ID)


# --- node processes -------------------------------------------------------------------------

class Launcher(testing.Launcher):
    """Starts node processes on the session's domain (from the repo, with the lecture's params
    file unless ``params=`` says otherwise); ``close()`` stops what still runs."""

    def __init__(self, log_dir: Path) -> None:
        super().__init__(log_dir, CHILD_ENV, params=(CONFIG,), cwd=REPO)


# --- the test process's own rclpy node ------------------------------------------------------

class RosHarness(testing.RosHarness):
    """rclpy initialized once, on the session's domain, in its own context, spun in a background
    thread. Each test gets a fresh node (the ``ros`` fixture), destroyed at teardown, so no
    publisher or subscription of one test is seen by the nodes of the next."""

    def __init__(self) -> None:
        super().__init__(DOMAIN_ID)


_harness: RosHarness | None = None


def harness() -> RosHarness:
    global _harness
    if _harness is None:
        _harness = RosHarness()
    return _harness


def shutdown() -> None:
    """End the session's rclpy context (if one was started) and release its domain."""
    global _harness
    if _harness is not None:
        _harness.shutdown()
        _harness = None
    ros_env.release_domain_id(DOMAIN_ID)


def runner_children(pid: int) -> dict[str, int]:
    """The node processes a runner (pid) started: name -> pid, found in /proc by their module,
    as its children or its fork server's (robot_control.launch.forkserver)."""
    from robot_control.launch.runner import NODES
    found: dict[str, int] = {}
    parents = {pid}
    for entry in Path('/proc').iterdir():  # the fork server: a child of the runner
        try:
            if b'robot_control.launch.forkserver' in (entry / 'cmdline').read_bytes().split(b'\0') and \
                    f'PPid:\t{pid}\n' in (entry / 'status').read_text():
                parents.add(int(entry.name))
        except (OSError, ValueError):
            continue
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int(next(ln.split()[1] for ln in (entry / 'status').read_text().splitlines()
                            if ln.startswith('PPid:')))
            cmdline = (entry / 'cmdline').read_bytes().split(b'\0')
        except (OSError, StopIteration, ValueError):
            continue
        if ppid not in parents:
            continue
        for name, module in NODES.items():
            if module.encode() in cmdline:
                found[name] = int(entry.name)
    return found


def bag_messages(bag: Path, topic: str, msg_class: Any) -> list[Any]:
    """The messages of one topic of a bag, decoded, in log-time order: what the recorder kept,
    which is whole where the test node's own readers may have missed samples under load."""
    from rclpy.serialization import deserialize_message

    from robot_control.bag import BagReader
    with BagReader(bag) as reader:
        return [deserialize_message(m.data, msg_class) for m in reader.messages(topic)]


def write_yaml(path: Path, data: Any) -> Path:
    import yaml
    path.write_text(yaml.safe_dump(data))
    return path


def params_override(path: Path, node: str, params: dict[str, Any]) -> Path:
    """A params file that sets ``params`` (nested) for ``node``."""
    return write_yaml(path, {node: {'ros__parameters': params}})


def class_rig(tmp_path_factory: pytest.TempPathFactory, name: str,
              make: Callable[[Launcher, TestNode, Path], Any]) -> Iterator[Any]:
    """A rig (``make(launcher, node, stats_path)``) with its own launcher and test node, for a
    class-scoped fixture: both are closed when the class is done."""
    d = tmp_path_factory.mktemp(name)
    launcher, node = Launcher(d / 'logs'), harness().node(name)
    try:
        yield make(launcher, node, d / 'controller.json')
    finally:
        launcher.close()
        node.destroy()

"""The layer rule: imports only go downward, with no circles and no private names across modules.

Layers, lowest first (docs/architecture.md): core; params and bag; results; ros; nodes (with
sim_bridge); launch; studies; testing and cli. rclpy and ROS message packages are imported only in
ros, nodes, launch and testing, and no node process loads scipy or matplotlib.
"""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
RANK = {'core': 0, 'params': 1, 'bag': 1, 'results': 2, 'ros': 3, 'nodes': 4, 'launch': 5, 'studies': 6,
        'testing': 7, 'cli': 7}
ROS_LAYERS = {'ros', 'nodes', 'launch', 'testing'}
ROS_PACKAGES = {'rclpy', 'rcl_interfaces', 'lifecycle_msgs', 'sensor_msgs', 'std_msgs', 'trajectory_msgs',
                'diagnostic_msgs', 'builtin_interfaces', 'rosgraph_msgs', 'geometry_msgs', 'rpyutils',
                'type_description_interfaces', 'service_msgs'}
NODE_MODULES = ('sim_bridge.sim_plant', 'robot_control.nodes.trajectory_publisher',
                'robot_control.nodes.computed_torque_controller', 'robot_control.nodes.bag_recorder',
                'robot_control.nodes.bag_replay', 'robot_control.nodes.foxglove_view')


def _modules() -> dict[str, Path]:
    found = {}
    for root in ('robot_control', 'sim_bridge'):
        for path in sorted((REPO / root).rglob('*.py')):
            parts = list(path.relative_to(REPO).with_suffix('').parts)
            if parts[-1] == '__init__':
                parts.pop()
            found['.'.join(parts)] = path
    return found


MODULES = _modules()


def layer(module: str) -> str | None:
    """The layer of one of our modules (None: the package's own __init__, which sits on top)."""
    parts = module.split('.')
    if parts[0] == 'sim_bridge':
        return 'nodes'
    return parts[1] if len(parts) > 1 else None


def _imports(path: Path, module: str) -> list[tuple[str, list[str], int]]:
    """(imported module, names taken from it, line) for every import, at any depth of the file."""
    package = module if path.name == '__init__.py' else module.rpartition('.')[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.extend((alias.name, [], node.lineno) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ''
            if node.level:
                up = package.split('.')[:len(package.split('.')) - node.level + 1]
                base = '.'.join(up + ([node.module] if node.module else []))
            found.append((base, [a.name for a in node.names], node.lineno))
    return found


def _ours(target: str) -> str | None:
    """The longest of our modules that `target` names, or None for third-party imports."""
    parts = target.split('.')
    for n in range(len(parts), 0, -1):
        if '.'.join(parts[:n]) in MODULES:
            return '.'.join(parts[:n])
    return None


def _violations() -> list[str]:
    bad = []
    for module, path in MODULES.items():
        mine = layer(module)
        for target, names, line in _imports(path, module):
            where = f'{path.relative_to(REPO) if path.is_relative_to(REPO) else path}:{line}'
            top = target.split('.')[0]
            if top in ROS_PACKAGES and mine not in ROS_LAYERS:
                bad.append(f'{where}: {target} imported in layer {mine}')
            theirs = _ours(target)
            if theirs is None:
                continue
            for name in names:  # `from package import module` imports the module
                if f'{theirs}.{name}' in MODULES:
                    theirs = f'{theirs}.{name}'
            other = layer(theirs)
            if mine is not None and other is not None and other != mine and RANK[other] >= RANK[mine]:
                bad.append(f'{where}: {mine} imports {theirs} ({other}), not below it')
            if other is None and mine is not None:
                bad.append(f'{where}: {mine} imports the package top level {theirs}')
            private = [n for n in names if n.startswith('_') and not n.startswith('__')
                       and f'{theirs}.{n}' not in MODULES]
            if private and theirs != module:
                bad.append(f'{where}: private {", ".join(private)} imported from {theirs}')
    return bad


def test_imports_go_only_downward_and_rclpy_stays_in_the_ros_layers():
    assert _violations() == []


def test_no_import_circle_between_modules():
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    for module, path in MODULES.items():
        for target, names, _ in _imports(path, module):
            theirs = _ours(target)
            if theirs is None or theirs == module:
                continue
            subs = [f'{theirs}.{n}' for n in names if f'{theirs}.{n}' in MODULES]
            graph[module].update(subs or [theirs])
    state: dict[str, int] = {}
    stack: list[str] = []
    circles: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                circles.append(' -> '.join(stack[stack.index(n):] + [n]))
            elif n not in state:
                visit(n)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    # a package's __init__ re-exporting its own modules is not a circle
    circles = [c for c in circles if not all(p.startswith(c.split(' -> ')[0]) for p in c.split(' -> '))]
    assert circles == []


@pytest.mark.parametrize('module', NODE_MODULES)
def test_a_node_process_loads_no_scipy_or_matplotlib(module):
    code = (f'import sys, {module}; '
            "print(' '.join(m for m in ('scipy', 'matplotlib') if m in sys.modules))")
    out = subprocess.run([sys.executable, '-c', code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == ''


def test_the_rule_catches_an_upward_import(tmp_path, monkeypatch):
    fake = tmp_path / 'bad.py'
    fake.write_text('import rclpy\nfrom robot_control.launch.runner import run\n')
    monkeypatch.setitem(MODULES, 'robot_control.core.bad', fake)
    found = _violations()
    assert any('rclpy imported in layer core' in v for v in found)
    assert any('core imports robot_control.launch.runner' in v for v in found)

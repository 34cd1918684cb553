"""Lint as tests, as ament packages do (cf. ament_flake8's test_flake8.py).

ruff (config: test/lint/ruff.toml) over the whole source tree, and mypy strict (config: the
[mypy] sections of setup.cfg) over the layers without rclpy: robot_control/core, params and bag.
Both must report zero findings; on failure the test prints them.
"""
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RUFF_PATHS = ['robot_control', 'sim_bridge', 'test', 'bench', 'examples']
MYPY_PATHS = ['robot_control/core', 'robot_control/params', 'robot_control/bag']


def _run(args: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, '-m', *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=300, check=False)


def test_ruff() -> None:
    proc = _run(['ruff', 'check', '--no-cache', '--config', 'test/lint/ruff.toml',
                 '--output-format', 'concise', *RUFF_PATHS])
    print(proc.stdout, proc.stderr)
    assert proc.returncode == 0, f'ruff found problems:\n{proc.stdout}{proc.stderr}'


def test_mypy() -> None:
    proc = _run(['mypy', '--config-file', 'setup.cfg', '--cache-dir', '/dev/null', *MYPY_PATHS])
    print(proc.stdout, proc.stderr)
    assert proc.returncode == 0, f'mypy found problems:\n{proc.stdout}{proc.stderr}'

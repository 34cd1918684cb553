"""The README's commands, run as written, in order, from a scratch folder that looks like a clone.

The commands block's offline studies run in test_readme_offline.py, beside this file. The
folder links the repository's top-level entries (`.venv`, `.ci`, `config`, ...), so outputs
land in its own `out/` and `runs/`. The only change to a command is its `ROS_DOMAIN_ID=<n>`,
which becomes the test's private loopback domain. The suite's own command (the second line) is
checked against `.ci/run`, not run from inside the suite. The running-stack block is in
test_readme_stack.py, so that the two run on separate workers.
"""
from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from support.readme import REPO, base_env, bash_blocks, commands_block, make_clone, run_lines, shell

from robot_control.ros import env as ros_env


@pytest.fixture
def clone(tmp_path: Path) -> Path:
    return make_clone(tmp_path)


@pytest.fixture
def domain() -> Iterator[int]:
    d = ros_env.allocate_domain_id()
    yield d
    ros_env.release_domain_id(d)


def test_the_two_commands_open_the_readme_and_ci_runs_the_second(clone: Path) -> None:
    first = bash_blocks()[0]
    assert len(first) == 2
    assert first[0].startswith('bash .ci/setup && ') and first[1].startswith('bash .ci/setup')
    assert first[1] in (REPO / '.ci' / 'run').read_text()
    done = shell(first[0], clone, base_env())
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert 'verdict: ok' in done.stdout and 'max |dq| 0.000e+00' in done.stdout, done.stdout


def test_the_commands_block_runs_as_written(clone: Path, domain: int) -> None:
    """The block's stack and bag commands; its offline studies run in test_readme_offline.py."""
    offline, stack = commands_block()
    assert any('study lecture_2r' in ln for ln in offline) and any('bag play' in ln for ln in stack)
    run_lines(stack, clone, domain)
    assert (clone / 'runs' / 'pd_rt' / 'metadata.yaml').is_file()
    assert list((clone / 'out' / 'report').glob('*.png'))

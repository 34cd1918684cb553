"""A bag directory whose name is not UTF-8 gives at most one error line in every bag tool,
never a traceback (report gave a 167-line matplotlib one, play a 2-line rcl parse error)."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from support.corpus import Corpus


@pytest.mark.parametrize('verb', ['info', 'reindex', 'play', 'report'])
def test_non_utf8_bag_name(corpus: Corpus, tmp_path: Path, verb: str) -> None:
    name = os.fsdecode(b'bag_\xff\xfe')
    bag = Path(shutil.copytree(corpus.clean, tmp_path / name))
    args = ['report', str(bag), '--out', str(tmp_path / 'out')] if verb == 'report' \
        else ['bag', verb, str(bag)]
    if verb == 'play':
        args += ['--duration', '0.05']
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID='171')
    done = subprocess.run([sys.executable, '-m', 'robot_control.cli.main', *args], cwd=tmp_path,
                          capture_output=True, text=True, errors='replace', timeout=120, env=env)
    assert 'Traceback' not in done.stderr + done.stdout, done.stderr[-3000:]
    lines = done.stderr.strip().splitlines()
    assert len(lines) <= 1, done.stderr[-3000:]
    if lines:
        assert done.returncode != 0, done.stderr

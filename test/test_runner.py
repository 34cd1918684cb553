"""robot_control.launch.runner's pure parts (no DDS)."""
from __future__ import annotations

import os
import re

import numpy as np
import pytest

from robot_control.launch.runner import offline_steps
from robot_control.results.analysis import RunData


def _run(stamps: list[int]) -> RunData:
    n = len(stamps)
    z = np.zeros((n, 2))
    return RunData(np.zeros(n), z, z, z, z, ['a', 'b'], state_stamp_ns=np.array(stamps, dtype=np.int64))


def test_rows_pair_with_offline_steps_by_stamp_across_a_missed_tick() -> None:
    t0, p = 1_797_000_000_000_000_000, 5_000_000   # 200 Hz, wall-clock stamps as in realtime
    stamps = [t0, t0 + p, t0 + 2 * p, t0 + 5 * p, t0 + 6 * p]   # ticks 3 and 4 were missed
    assert offline_steps(_run(stamps), 200.0).tolist() == [0, 1, 2, 5, 6]


def test_without_stamps_rows_are_steps() -> None:
    d = _run([0, 1, 2])
    d.state_stamp_ns = None
    assert offline_steps(d, 200.0).tolist() == [0, 1, 2]


@pytest.mark.parametrize('namespace, remaps, needle', [
    ('a' * 250, (), 'RMW_NAMESPACE_MAX_NAME_LENGTH'),
    ('arm1', ('joint_states:=',), "'' is not a topic name"),
    ('', ('joint_states:=bad:name',), "'bad:name' is not a topic name"),
])
def test_names_are_checked_by_rcls_rules_before_any_process(namespace, remaps, needle) -> None:
    from robot_control.core.validation import ConfigError
    from robot_control.launch.runner import check_names, namespace_prefix
    with pytest.raises(ConfigError, match=re.escape(needle)):
        check_names(namespace_prefix(namespace), remaps)
    check_names('/arm1', ('joint_states:=arm/joint_states',))   # valid names pass


def test_a_dead_runners_work_folder_is_removed_and_a_live_ones_kept(tmp_path, monkeypatch) -> None:
    import subprocess
    import sys
    import tempfile

    from robot_control.launch import runner
    monkeypatch.setattr(tempfile, 'gettempdir', lambda: str(tmp_path))
    dead = subprocess.run([sys.executable, '-c', 'import os; print(os.getpid())'], capture_output=True,
                          text=True).stdout.strip()
    for name, pid in (('dead', dead), ('alive', '1'), ('nopid', None)):
        folder = tmp_path / f'{runner.WORK_PREFIX}{name}'
        folder.mkdir()
        if pid is not None:
            (folder / 'runner.pid').write_text(pid)
    assert runner.remove_stale_work_dirs() == 1
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == [f'{runner.WORK_PREFIX}alive', f'{runner.WORK_PREFIX}nopid']


def test_a_second_run_on_a_bag_in_use_is_refused_before_any_process(tmp_path, monkeypatch) -> None:
    """The bag directory is locked for the run: a second run (here: another process holding the
    lock) is refused in one line that names the holder; the kernel drops the lock of a killed one."""
    import subprocess
    import sys

    from robot_control.core.validation import ConfigError
    from robot_control.launch import runner
    bag = tmp_path / 'runs' / 'bag'
    bag.parent.mkdir()
    holder = subprocess.Popen([sys.executable, '-c', (
        'import sys, time; from robot_control.bag import BagLock; BagLock(sys.argv[1]).acquire(); '
        'print("held", flush=True); time.sleep(600)'), str(bag)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == 'held'
        started: list[str] = []
        monkeypatch.setattr(runner, 'start_node', lambda name, *a, **k: started.append(name))
        with pytest.raises(ConfigError) as err:
            runner.run(runner.RunOptions(config='config/lecture_2r.yaml', case='fast', bag=bag))
        assert str(err.value) == f'--bag: {bag} is being written by another run (pid {holder.pid})'
        assert started == [] and not bag.exists()
    finally:
        holder.kill()
        holder.wait()
    # killed without releasing: the lock went with the process; the file is taken over and removed
    with runner.lock_bag_dir(bag, '--bag') as lock:
        assert lock.path.read_text() == str(os.getpid())
    assert list(bag.parent.iterdir()) == []

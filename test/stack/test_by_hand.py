"""The four nodes started by hand with config/by_hand.yaml, as its comment says: the plant says
it is done in one line, and the bag is finalised after the others stop, the recorder last."""
from __future__ import annotations

import shutil
import signal
import subprocess
from pathlib import Path

from support.stack import CHILD_ENV, REPO

NODES = ('bag_recorder', 'computed_torque_controller', 'trajectory_publisher')


def test_the_by_hand_recipe_runs_and_the_plant_says_it_is_done(tmp_path: Path) -> None:
    for entry in ('config', '.venv'):
        (tmp_path / entry).symlink_to(REPO / entry)
    args = ['--ros-args', '--params-file', 'config/lecture_2r.yaml', '--params-file', 'config/by_hand.yaml']
    logs = {n: open(tmp_path / f'{n}.log', 'w') for n in (*NODES, 'sim_plant')}
    procs = {n: subprocess.Popen([str(REPO / '.venv' / 'bin' / n), *args], cwd=tmp_path, env=CHILD_ENV,
                                 stdout=logs[n], stderr=subprocess.STDOUT) for n in NODES}
    try:
        plant = subprocess.run([str(REPO / '.venv' / 'bin' / 'sim_plant'), *args], cwd=tmp_path,
                               env=CHILD_ENV, capture_output=True, text=True, timeout=90)
        assert plant.returncode == 0, plant.stdout[-2000:] + plant.stderr[-2000:]
        done = [ln for ln in (plant.stdout + plant.stderr).splitlines() if ']: done: ' in ln]
        assert len(done) == 1 and 'done: 400 steps (2 s of plant.duration)' in done[0], done
        for name in reversed(NODES):   # kill -INT %3 %2 %1: the recorder last
            procs[name].send_signal(signal.SIGINT)
            assert procs[name].wait(30) in (0, 130, -2), (tmp_path / f'{name}.log').read_text()[-2000:]
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
        for f in logs.values():
            f.close()
    bag = tmp_path / 'runs' / 'by_hand'
    assert (bag / 'metadata.yaml').is_file()
    info = subprocess.run([str(REPO / '.venv' / 'bin' / 'robot-control'), 'bag', 'info', str(bag)],
                          capture_output=True, text=True, timeout=60)
    assert info.returncode == 0 and 'joint_states' in info.stdout, info.stdout + info.stderr
    shutil.rmtree(bag)

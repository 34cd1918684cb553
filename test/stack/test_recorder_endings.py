"""How a run ends when a node dies or the bag's disk fills up: one line, a non-zero exit, a
bag that opens (finalised by the recorder, or repaired by the runner), no traceback, no temp
folder left.

The runner runs as a user runs it (``robot-control run``, its own private loopback domain),
with ``TMPDIR`` pointed at a folder of the test, so its work folder can be checked. The disk
is a 300 KiB tmpfs, mounted as root; the tests that need it skip where mounting is not
permitted.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml
from rclpy.qos import QoSProfile
from rosbags.rosbag2 import Reader as RbReader
from sensor_msgs.msg import JointState
from support.stack import (
    CONFIG,
    RECORDER,
    REPO,
    START_TIMEOUT,
    Launcher,
    TestNode,
    runner_children,
    wait_until,
)

from robot_control.bag import BagReader, reindex
from robot_control.ros.messages import ns_stamp
from robot_control.ros.names import STATE_QOS, STATE_TOPIC

RUN_TIMEOUT = 150.0


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A 300 KiB tmpfs, unmounted at teardown; skips where mounting is not permitted."""
    mount = tmp_path / 'disk'
    mount.mkdir()
    if shutil.which('mount') is None:
        pytest.skip('no mount command: cannot make a small tmpfs')
    done = subprocess.run(['mount', '-t', 'tmpfs', '-o', 'size=300k', 'tmpfs', str(mount)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f'mounting a 300 KiB tmpfs is not permitted here (needs root): {done.stderr.strip()}')
    try:
        yield mount
    finally:
        if subprocess.run(['umount', str(mount)], capture_output=True).returncode != 0:
            subprocess.run(['umount', '-l', str(mount)], capture_output=True)


def _run(tmp_path: Path, bag: Path) -> tuple[subprocess.Popen[str], Path]:
    """`robot-control run` of the 2 min case in realtime; its TMPDIR is an empty folder of ours."""
    tmpdir = tmp_path / 'tmpdir'
    tmpdir.mkdir()
    env = {**{k: v for k, v in os.environ.items() if k != 'ROS_DOMAIN_ID'},  # it takes a free domain
           'TMPDIR': str(tmpdir), 'PYTHONUNBUFFERED': '1', 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    cmd = [str(Path(sys.executable).with_name('robot-control')), 'run', str(CONFIG), '--case', 'slow',
           '--mode', 'realtime', '--bag', str(bag)]
    return subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True), tmpdir


def _finish(proc: subprocess.Popen[str]) -> tuple[str, list[str]]:
    try:
        out, err = proc.communicate(timeout=RUN_TIMEOUT)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith('robot-control run: domain')]
    return out, lines


def _mcap_size(bag: Path) -> int:
    return sum(f.stat().st_size for f in bag.glob('*.mcap')) if bag.is_dir() else 0


def _rosbags_count(bag: Path) -> int:
    with RbReader(bag) as rb:
        n = sum(1 for _ in rb.messages())
        assert n == rb.message_count
    return n


def _stamps(line: str) -> tuple[str, str]:
    """(the newest state the recorder took, the newest state the bag holds), as it says them."""
    at = re.search(r'at state stamp (\S+) s', line)
    upto = re.search(r'states up to stamp (\S+) s', line)
    assert at and upto, line
    return at.group(1), upto.group(1)


def _meta_count(bag: Path) -> int:
    return int(yaml.safe_load((bag / 'metadata.yaml').read_text())
               ['rosbag2_bagfile_information']['message_count'])


@pytest.mark.parametrize('victim, how', [('computed_torque_controller', 'finalised with'),
                                         ('bag_recorder', 'repaired by reindex: ')],
                         ids=['controller', 'recorder'])
def test_a_killed_node_ends_the_run_with_one_line_and_a_bag_that_opens(tmp_path: Path, victim: str,
                                                                       how: str) -> None:
    bag = tmp_path / 'bag'
    proc, tmpdir = _run(tmp_path, bag)
    try:
        # mid-run: once the recorder has written some chunks of it
        wait_until(lambda: _mcap_size(bag) > 50_000 or proc.poll() is not None, RUN_TIMEOUT,
                   'the bag to fill')
        assert proc.poll() is None, proc.communicate()
        nodes = wait_until(lambda: (c := runner_children(proc.pid)) and victim in c and c, START_TIMEOUT,
                           'the nodes')
        os.kill(nodes[victim], signal.SIGKILL)
    finally:
        out, err = _finish(proc)
    assert proc.returncode == 1, out + '\n'.join(err)
    assert len(err) == 1, err
    line = err[0]
    assert f'{victim} killed by SIGKILL' in line and 'run stopped after' in line, line
    assert 'Traceback' not in out + line and 'verdict' not in out
    assert how in line, line
    found = re.search(r"(?:finalised with |reindex: )(\d+) messages", line)
    assert found, line
    n_said = int(found.group(1))
    assert (bag / 'metadata.yaml').is_file()
    n = _rosbags_count(bag)
    assert n == n_said == _meta_count(bag) > 500
    if victim == 'computed_torque_controller':  # the recorder finished it: it counts what it wrote
        stats = json.loads((bag / 'run' / 'bag_recorder.json').read_text())
        assert stats['messages'] == n and stats['finalised'] is True
    assert list(tmpdir.iterdir()) == [], 'the runner left its work folder'


def test_full_disk_ends_the_run_saying_what_was_saved(tmp_path: Path, small_disk: Path) -> None:
    bag = small_disk / 'bag'
    proc, tmpdir = _run(tmp_path, bag)
    out, err = _finish(proc)
    assert proc.returncode == 1, out + '\n'.join(err)
    assert len(err) == 1, err
    line = err[0]
    assert 'Traceback' not in out + line and 'verdict' not in out
    assert 'bag_recorder exited with code 1: out of disk space at state stamp' in line, line
    assert 'after the first state' in line and 'run stopped after' in line, line
    saved = int(re.search(r'saved (\d+) messages', line).group(1))
    at, upto = _stamps(line)
    assert at == upto, 'a state the recorder took was lost'
    assert f'bag {bag} finalised with {saved} messages' in line, line
    assert list(tmpdir.iterdir()) == [], 'the runner left its work folder'
    assert not (bag / '.reserve').exists()
    if 'node logs not saved' in line:  # no room for them: said after the real failure, none half-copied
        assert not (bag / 'run').exists()
    else:  # the recorder's own log says it once, without a traceback
        log = (bag / 'run' / 'bag_recorder.log').read_text()
        assert 'Traceback' not in log and log.count('out of disk space') == 1, log
    assert _rosbags_count(bag) == saved == _meta_count(bag) > 1000
    out_ri = reindex(bag)  # what reached the disk is all there: nothing more to recover, nothing lost
    assert out_ri['message_count'] == saved


def test_recorder_on_a_full_disk_stops_says_so_in_one_line_and_finishes_the_bag(
        launch: Launcher, ros: TestNode, tmp_path: Path, small_disk: Path) -> None:
    bag = small_disk / 'bag'
    deep = QoSProfile(depth=1000, reliability=STATE_QOS.reliability, durability=STATE_QOS.durability)
    pub = ros.publisher(JointState, STATE_TOPIC, deep)
    rec = launch.start('bag_recorder', RECORDER, '-p', f'bag_path:={bag}', '-p', f'topics:=["{STATE_TOPIC}"]',
                       '-p', f'stats_file:={tmp_path / "recorder.json"}', params=[])
    wait_until(lambda: pub.get_subscription_count() >= 1, START_TIMEOUT, 'the recorder to subscribe')
    msg = JointState(name=[f'joint{i}' for i in range(20)], position=[0.1] * 20, velocity=[0.2] * 20)
    k = 0
    while rec.running() and k < 200_000:   # about 500 B a state: the disk is full within 600
        msg.header.stamp = ns_stamp(1_000_000_000 + k * 5_000_000)
        pub.publish(msg)
        k += 1
        if k % 50 == 0:
            time.sleep(0.01)  # the recorder's pace: its queue keeps up, nothing is dropped unseen
    assert rec.wait(START_TIMEOUT) == 1, rec.tail()
    log = rec.output()
    assert 'Traceback' not in log, log
    errors = rec.lines('out of disk space')
    assert len(errors) == 1 and 'ERROR' in errors[0], log
    assert 'at state stamp ' in errors[0] and '(finalised)' in errors[0], errors[0]
    saved = int(re.search(r'saved (\d+) messages', errors[0]).group(1))
    assert _stamps(errors[0])[0] == _stamps(errors[0])[1], 'a state the recorder took was lost'
    with BagReader(bag) as r:
        assert r.indexed and r.message_count == saved > 100
    stats = json.loads((tmp_path / 'recorder.json').read_text())
    assert (stats['messages'] == saved and stats['finalised'] is True
            and 'out of disk space' in stats['failure'])
    assert _rosbags_count(bag) == saved
    assert reindex(bag)['message_count'] == saved


@pytest.mark.parametrize('late, expected', [(40, 140), (0, 1000)], ids=['all-come', 'never-come'])
def test_the_recorder_finishes_once_it_holds_the_counts_of_its_expected_counts_file(
        launch: Launcher, ros: TestNode, tmp_path: Path, late: int, expected: int) -> None:
    """The runner's ending: once expected_counts_file appears, the recorder takes messages until it
    holds its counts (those still on their way too), at most expected_counts_timeout, then finishes
    the bag and exits 0 on its own. A file older than the recorder (another run's) is ignored."""
    bag, want = tmp_path / 'bag', tmp_path / 'expected.json'
    want.write_text(json.dumps({STATE_TOPIC: 1}))
    os.utime(want, (time.time() - 60, time.time() - 60))
    # a deep history, as the stack's publishers keep: a sample the recorder misses is sent again
    pub = ros.publisher(JointState, STATE_TOPIC, QoSProfile(depth=1000, reliability=STATE_QOS.reliability,
                                                            durability=STATE_QOS.durability))
    rec = launch.start('bag_recorder', RECORDER, '-p', f'bag_path:={bag}', '-p', f'topics:=["{STATE_TOPIC}"]',
                       '-p', f'stats_file:={tmp_path / "recorder.json"}',
                       '-p', f'expected_counts_file:={want}', '-p', 'expected_counts_timeout:=1.5', params=[])
    wait_until(lambda: pub.get_subscription_count() >= 1, START_TIMEOUT, 'the recorder to subscribe')
    rec.wait_log('recording')
    msg = JointState(name=['joint1', 'joint2'], position=[0.1, 0.2], velocity=[0.0, 0.0])

    def send(n: int, first: int) -> None:
        for k in range(first, first + n):
            msg.header.stamp = ns_stamp(1_000_000_000 + k * 5_000_000)
            pub.publish(msg)
            time.sleep(0.002)
    send(100, 0)
    assert rec.running(), 'the old file ended the recording: ' + rec.tail()
    t0 = time.monotonic()
    tmp = tmp_path / 'expected.tmp'
    tmp.write_text(json.dumps({STATE_TOPIC: expected, '/not_recorded': 5}))
    tmp.replace(want)
    send(late, 100)   # after the file: still on their way, as a stopped publisher's last ones
    assert rec.wait(START_TIMEOUT) == 0, rec.tail()
    took = time.monotonic() - t0
    stats = json.loads((tmp_path / 'recorder.json').read_text())
    if late:
        assert stats['topics'] == {STATE_TOPIC: 140} and took < 1.5, (stats, took)
        assert not rec.lines('stopping without'), rec.output()
    else:   # bounded: the bag is finished with what came, and the line says what is missing
        assert stats['topics'] == {STATE_TOPIC: 100} and took >= 1.5, (stats, took)
        assert len(rec.lines('stopping without')) == 1, rec.output()
        assert "{'/joint_states': 900}" in rec.output(), rec.output()
    with BagReader(bag) as r:
        assert r.message_count == stats['messages'] and r.indexed

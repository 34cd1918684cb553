"""`robot-control bag info|reindex|play`: on a real stack bag, a bag written by rosbags, a
truncated copy (a killed recording), and inputs that are not bags (one line, no traceback)."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from argparse import Namespace
from pathlib import Path

import numpy as np
import pytest
import yaml

from robot_control.bag import BagReader
from robot_control.cli.bag import main as bag_main
from robot_control.cli.bag import play_command
from robot_control.ros import env as ros_env

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / 'config' / 'lecture_2r.yaml'
#: What this module needs a run to have recorded in full (not /clock: a lost /clock message
#: is the recorder's problem, not what is tested here).
NEEDED = ('/joint_states', '/effort_controller/commands', '/desired_trajectory')


def cli(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """``robot-control bag ...`` as a user runs it (own process: real stderr, exit code)."""
    return subprocess.run([sys.executable, '-m', 'robot_control.cli.main', 'bag', *args], cwd=REPO,
                          capture_output=True, text=True, timeout=60,
                          env=os.environ.copy() if env is None else env)


def one_line_error(done: subprocess.CompletedProcess) -> str:
    assert done.returncode != 0, done.stdout
    assert 'Traceback' not in done.stderr and 'Traceback' not in done.stdout, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    return lines[0]


@pytest.fixture(scope='module')
def recorded_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, int]]:
    """A lockstep stack run (the runner takes its own private loopback domain), and the
    per-topic counts the runner found by reading every message of the bag."""
    from robot_control.launch.runner import RunOptions, run
    bag = tmp_path_factory.mktemp('real') / 'lockstep'
    summary = run(RunOptions(config=CONFIG, law='computed_torque', case='fast', mode='lockstep', bag=bag,
                             mass_error=0.1, com_error=0.05, compare_offline=False))
    topics = summary['messages']['topics']
    assert all(topics[t]['published'] == topics[t]['recorded'] for t in NEEDED), topics
    return bag, {**{t: c['recorded'] for t, c in topics.items()}, **summary['messages']['also_recorded']}


@pytest.fixture(scope='module')
def real_bag(recorded_run: tuple[Path, dict[str, int]]) -> Path:
    return recorded_run[0]


@pytest.fixture(scope='module')
def stack_topics(recorded_run: tuple[Path, dict[str, int]]) -> dict[str, int]:
    return recorded_run[1]


def write_rosbags_bag(path: Path, custom_type: bool = False) -> dict[str, int]:
    """A rosbag2 MCAP bag written by rosbags' Writer; returns topic -> count."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    JS = store.types['sensor_msgs/msg/JointState']
    Header, Stamp = store.types['std_msgs/msg/Header'], store.types['builtin_interfaces/msg/Time']
    String = store.types['std_msgs/msg/String']
    t0 = 1_700_000_000_000_000_000
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        js = w.add_connection('/joint_states', 'sensor_msgs/msg/JointState', typestore=store)
        chat = w.add_connection('/chatter', 'std_msgs/msg/String', typestore=store)
        for i in range(30):
            msg = JS(header=Header(stamp=Stamp(sec=i, nanosec=0), frame_id=''), name=['a'],
                     position=np.array([float(i)]), velocity=np.array([0.0]), effort=np.array([], float))
            w.write(js, t0 + i * 10_000_000, store.serialize_cdr(msg, 'sensor_msgs/msg/JointState'))
        for i in range(7):
            w.write(chat, t0 + i * 30_000_000,
                    store.serialize_cdr(String(data=f'm{i}'), 'std_msgs/msg/String'))
        counts = {'/joint_states': 30, '/chatter': 7}
        if custom_type:
            from rosbags.typesys import get_types_from_msg
            store.register(get_types_from_msg('float64 x\n', 'not_installed_pkg/msg/Thing'))
            Thing = store.types['not_installed_pkg/msg/Thing']
            thing = w.add_connection('/thing', 'not_installed_pkg/msg/Thing', typestore=store)
            w.write(thing, t0 + 1, store.serialize_cdr(Thing(x=1.5), 'not_installed_pkg/msg/Thing'))
            counts['/thing'] = 1
    return counts


@pytest.fixture(scope='module')
def rosbags_bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, int]]:
    bag = tmp_path_factory.mktemp('rb') / 'rosbags_bag'
    return bag, write_rosbags_bag(bag)


@pytest.fixture
def truncated(real_bag: Path, tmp_path: Path) -> Path:
    """A copy of the real bag with its .mcap cut at half its size (metadata.yaml kept)."""
    copy = tmp_path / 'truncated'
    shutil.copytree(real_bag, copy, ignore=shutil.ignore_patterns('run'))
    mcap = next(copy.glob('*.mcap'))
    data = mcap.read_bytes()
    mcap.write_bytes(data[:len(data) // 2])
    return copy


def info_counts(stdout: str) -> tuple[int, dict[str, int]]:
    total = None
    topics: dict[str, int] = {}
    for line in stdout.splitlines():
        if line.startswith('Messages:'):
            total = int(line.split(':', 1)[1])
        if 'Topic: ' in line:
            parts = dict(p.strip().split(': ', 1) for p in line.split('Topic information:')[-1].split('|'))
            topics[parts['Topic']] = int(parts['Count'])
    assert total is not None, stdout
    return total, topics


# -- info ------------------------------------------------------------------------------------

def test_info_on_the_real_bag(real_bag: Path, stack_topics: dict[str, int]) -> None:
    done = cli('info', str(real_bag))
    assert done.returncode == 0, done.stderr
    total, topics = info_counts(done.stdout)
    assert topics == stack_topics
    assert total == sum(stack_topics.values())
    assert 'ROS Distro:        jazzy' in done.stdout
    assert '  QoS: reliable, transient_local' in done.stdout  # the setpoints
    assert 'Warning' not in done.stdout


def test_info_on_a_rosbags_bag(rosbags_bag: tuple[Path, dict[str, int]]) -> None:
    bag, counts = rosbags_bag
    done = cli('info', str(bag))
    assert done.returncode == 0, done.stderr
    total, topics = info_counts(done.stdout)
    assert topics == counts and total == sum(counts.values())


def test_info_on_a_truncated_bag_counts_what_is_readable(truncated: Path,
                                                         stack_topics: dict[str, int]) -> None:
    with BagReader(truncated) as reader:
        readable = {name: t.count for name, t in reader.topics.items()}
        assert not reader.indexed
    done = cli('info', str(truncated))
    assert done.returncode == 0, done.stderr
    total, topics = info_counts(done.stdout)
    assert topics == readable
    assert 0 < total < sum(stack_topics.values())
    assert 'bag not finalized' in done.stdout and 'run reindex' in done.stdout


def test_info_json(real_bag: Path, stack_topics: dict[str, int]) -> None:
    import json
    done = cli('info', str(real_bag), '--json')
    assert done.returncode == 0, done.stderr
    info = json.loads(done.stdout)
    assert {t['name']: t['count'] for t in info['topics']} == stack_topics
    assert info['indexed'] and info['complete']


# -- reindex ---------------------------------------------------------------------------------

def metadata(bag: Path) -> dict:
    return yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']


def test_reindex_truncated_bag_rebuilds_summary_and_metadata(truncated: Path,
                                                             stack_topics: dict[str, int]) -> None:
    with BagReader(truncated) as reader:
        # a topic whose channel record was cut off is listed (from the stale metadata) with 0
        readable = {name: t.count for name, t in reader.topics.items() if t.count}
        first = [m.data for m in reader.messages()]
    assert metadata(truncated)['message_count'] == sum(stack_topics.values())  # stale, from the full run
    done = cli('reindex', str(truncated))
    assert done.returncode == 0, done.stderr
    mcap = next(truncated.glob('*.mcap')).name
    assert f'rebuilt the summary of {mcap} (original kept as {mcap}.orig)' in done.stdout
    assert f'{sum(readable.values())} messages' in done.stdout
    meta = metadata(truncated)
    assert meta['message_count'] == sum(readable.values())
    counts = {t['topic_metadata']['name']: t['message_count'] for t in meta['topics_with_message_count']}
    # a topic whose channel record survived the cut but none of its messages stays, with 0 (T6: the
    # recorder's first /diagnostics came just before the cut)
    assert {k: v for k, v in counts.items() if v} == readable and set(counts) <= set(stack_topics), counts
    assert meta['relative_file_paths'] == [mcap]
    with BagReader(truncated) as reader:
        assert reader.indexed and reader.complete
        assert [m.data for m in reader.messages()] == first
    again = cli('info', str(truncated))
    assert again.returncode == 0 and 'Warning' not in again.stdout, again.stdout


def test_reindex_complete_bags_rewrites_only_metadata(real_bag: Path, stack_topics: dict[str, int],
                                                      rosbags_bag: tuple[Path, dict[str, int]],
                                                      tmp_path: Path) -> None:
    from rosbags.rosbag2 import Reader
    for src, counts in ((real_bag, stack_topics), rosbags_bag):
        bag = tmp_path / src.name
        shutil.copytree(src, bag, ignore=shutil.ignore_patterns('run'))
        (bag / 'metadata.yaml').unlink()  # rebuilt from the files alone
        mcap = next(bag.glob('*.mcap'))
        before = mcap.read_bytes()
        done = cli('reindex', str(bag))
        assert done.returncode == 0, done.stderr
        assert 'no file rewritten' in done.stdout
        assert mcap.read_bytes() == before
        meta = metadata(bag)
        assert {t['topic_metadata']['name']: t['message_count']
                for t in meta['topics_with_message_count']} == counts
        with Reader(bag) as rb:  # another tool reads the rebuilt metadata.yaml
            assert rb.message_count == sum(counts.values())
            assert {c.topic: c.msgcount for c in rb.connections} == counts


# -- not bags --------------------------------------------------------------------------------

def not_bags(tmp: Path) -> dict[str, Path]:
    (tmp / 'empty_dir').mkdir()
    (tmp / 'text.mcap').write_text('hello\n')
    (tmp / 'empty.mcap').write_bytes(b'')
    (tmp / 'magic_only.mcap').write_bytes(b'\x89MCAP0\r\n\x01')
    (tmp / 'bad_meta').mkdir()
    (tmp / 'bad_meta' / 'metadata.yaml').write_text('rosbag2_bagfile_information: [1, 2\n')
    (tmp / 'missing_file').mkdir()
    (tmp / 'missing_file' / 'metadata.yaml').write_text(yaml.safe_dump({'rosbag2_bagfile_information': {
        'version': 9, 'storage_identifier': 'mcap', 'relative_file_paths': ['gone_0.mcap']}}))
    return {'nonexistent': tmp / 'nope', 'empty directory': tmp / 'empty_dir', 'text file': tmp / 'text.mcap',
            'empty file': tmp / 'empty.mcap', 'cut header': tmp / 'magic_only.mcap',
            'bad metadata.yaml, no mcap': tmp / 'bad_meta', 'listed file missing': tmp / 'missing_file'}


@pytest.mark.parametrize('verb', ['info', 'reindex'])
def test_not_a_bag_is_one_line_and_non_zero(verb: str, tmp_path: Path) -> None:
    for what, path in not_bags(tmp_path).items():
        line = one_line_error(cli(verb, str(path)))
        assert line.startswith(f'robot-control bag {verb}: '), (what, line)
        assert str(path) in line, (what, line)


@pytest.fixture
def domain_env() -> dict[str, str]:
    """A private loopback domain, in case a play got as far as starting the node."""
    domain = ros_env.allocate_domain_id()
    try:
        yield ros_env.ros_environment(domain)
    finally:
        ros_env.release_domain_id(domain)


def test_play_bad_input_is_one_line(real_bag: Path, tmp_path: Path, domain_env: dict[str, str]) -> None:
    for what, path in not_bags(tmp_path).items():
        line = one_line_error(cli('play', str(path), env=domain_env))
        assert str(path) in line, (what, line)
    assert 'topics: /nope not in the bag' in one_line_error(
        cli('play', str(real_bag), '--topics', '/joint_states', '/nope', env=domain_env))
    assert "remap: expected 'old:=new'" in one_line_error(
        cli('play', str(real_bag), '--remap', '/joint_states', env=domain_env))
    assert 'unrecognized arguments: --fast' in one_line_error(cli('play', str(real_bag), '--fast',
                                                                  env=domain_env))
    assert 'rate: must be > 0' in one_line_error(cli('play', str(real_bag), '--rate', '-1', env=domain_env))
    custom = tmp_path / 'custom'
    write_rosbags_bag(custom, custom_type=True)
    line = one_line_error(cli('play', str(custom), '--topics', '/thing', env=domain_env))
    assert 'topic /thing: message type not_installed_pkg/msg/Thing is not installed' in line, line
    # all topics: what can be played is (as /tf is skipped: tf2_msgs has no wheel), with one line
    played = cli('play', str(custom), env=domain_env)
    said = [ln for ln in (played.stdout + played.stderr).splitlines() if '/thing' in ln]
    assert played.returncode == 0 and len(said) == 1, played.stdout + played.stderr
    assert 'topic /thing not played: its type not_installed_pkg/msg/Thing is not installed' in said[0]


@pytest.mark.parametrize('env_change', [
    {'ROS_DOMAIN_ID': None}, {'ROS_DOMAIN_ID': '0'}, {'ROS_AUTOMATIC_DISCOVERY_RANGE': None},
    {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}])
def test_play_refuses_without_loopback_and_private_domain(real_bag: Path, env_change: dict) -> None:
    env = {k: v for k, v in os.environ.items() if k not in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')}
    env.update({'ROS_DOMAIN_ID': '57', 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'})
    for k, v in env_change.items():
        if v is None:
            env.pop(k)
        else:
            env[k] = v
    done = cli('play', str(real_bag), env=env)
    line = one_line_error(done)
    assert done.returncode == 3
    assert 'ROS_DOMAIN_ID' in line and 'ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST' in line, line
    assert 'domain 0 is never used' in line


def test_play_flags_become_the_node_parameters(real_bag: Path, tmp_path: Path) -> None:
    from robot_control.nodes.bag_replay import options_from_params
    argv, opts = play_command(str(real_bag), [
        '--rate', '2', '--start-offset', '0.5', '--duration', '1', '--loop', '--topics', '/joint_states',
        '/clock',
        '--remap', '/joint_states:=/replayed/joint_states', '--wait-for-subscribers', '2', '--wait-timeout',
        '5',
        '--delay', '0.25', '--stats-file', str(tmp_path / 's.json'), '--ros-args', '--log-level', 'warn'])
    assert argv[1:4] == ['-m', 'robot_control.nodes.bag_replay', '--ros-args']
    assert argv[-2:] == ['--log-level', 'warn']
    params = {}
    for flag, value in zip(argv[4:-2:2], argv[5:-2:2], strict=False):
        assert flag == '-p'
        name, _, text = value.partition(':=')
        params[name] = yaml.safe_load(text)  # how rcl reads a -p value
    assert options_from_params(params) == opts
    assert opts.rate == 2.0 and opts.loop and opts.topics == ['/joint_states', '/clock']
    assert opts.remap == {'/joint_states': '/replayed/joint_states'}
    assert opts.bag_path == str(real_bag.resolve())


def test_main_in_process_returns_codes(real_bag: Path, stack_topics: dict[str, int],
                                       capsys: pytest.CaptureFixture[str]) -> None:
    assert bag_main(Namespace(verb='info', bag=str(real_bag), rest=[])) == 0
    assert f'Messages:          {sum(stack_topics.values())}' in capsys.readouterr().out
    assert bag_main(Namespace(verb='info', bag='/nonexistent/bag', rest=[])) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ['robot-control bag info: /nonexistent/bag: no such file or directory']
    assert bag_main(Namespace(verb='info', bag=str(real_bag), rest=['--bogus'])) == 2

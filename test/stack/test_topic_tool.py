"""Stack test of `robot-control topic` (robot_control.ros.topic_tool) against a real publisher.

A talker subprocess (test/support/talker.py) runs on a private domain with loopback-only
discovery; each tool command runs as its own subprocess, as a user would run it.
"""
import os
import re
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from robot_control.ros import env as ros_env

REPO = Path(__file__).resolve().parents[2]
TALKER = Path(__file__).resolve().parents[1] / 'support' / 'talker.py'
TOOL_TIMEOUT = 40.0


@pytest.fixture(scope='module')
def domain_env():
    domain_id = ros_env.allocate_domain_id()
    env = ros_env.ros_environment(domain_id)
    env['PYTHONPATH'] = os.pathsep.join([str(REPO)] + [p for p in env.get('PYTHONPATH',
                                                                          '').split(os.pathsep) if p])
    try:
        yield env
    finally:
        ros_env.release_domain_id(domain_id)


@pytest.fixture(scope='module')
def talker(domain_env):
    proc = subprocess.Popen([sys.executable, str(TALKER), '--timeout', '300'], env=domain_env,
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()  # READY, or '' if it died
        assert line.strip() == 'READY', \
            f'talker failed: {proc.stderr.read() if proc.poll() is not None else line}'
        yield proc
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


def run_tool(env, *args, timeout=TOOL_TIMEOUT):
    return subprocess.run([sys.executable, '-m', 'robot_control.ros.topic_tool', *args],
                          env=env, cwd=REPO, capture_output=True, text=True, timeout=timeout)


def assert_one_line_error(res, *needles):
    assert res.returncode == 1, (res.returncode, res.stdout, res.stderr)
    err_lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(err_lines) == 1, res.stderr
    assert 'Traceback' not in res.stderr
    for needle in needles:
        assert needle in err_lines[0], err_lines[0]


def test_list_shows_talker_topics_with_types(domain_env, talker):
    res = run_tool(domain_env, 'list', '-t', '--spin-time', '4')  # discovery can take ~3 s here
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    assert '/joint_states [sensor_msgs/msg/JointState]' in lines
    assert '/best_effort [std_msgs/msg/Float64MultiArray]' in lines
    assert '/latched [std_msgs/msg/String]' in lines
    plain = run_tool(domain_env, 'list', '--spin-time', '4')
    assert plain.returncode == 0, plain.stderr
    assert '/joint_states' in plain.stdout.splitlines()
    assert '[' not in plain.stdout


def test_echo_once_prints_yaml(domain_env, talker):
    import yaml
    res = run_tool(domain_env, 'echo', '/joint_states', '--once', '--timeout', '20')
    assert res.returncode == 0, res.stderr
    docs = [d for d in res.stdout.split('---\n') if d.strip()]
    assert len(docs) == 1, res.stdout
    msg = yaml.safe_load(docs[0])
    assert msg['name'] == ['shoulder', 'elbow']
    assert msg['position'] == [0.25, -1.5]
    assert msg['velocity'][0] >= 1.0
    assert set(msg['header']) == {'stamp', 'frame_id'}
    assert msg['header']['stamp']['sec'] > 0


def test_echo_field_and_count(domain_env, talker):
    import yaml
    res = run_tool(domain_env, 'echo', 'joint_states', '--field', 'position', '--count', '3',
                   '--timeout', '20')
    assert res.returncode == 0, res.stderr
    docs = [yaml.safe_load(d) for d in res.stdout.split('---\n') if d.strip()]
    assert docs == [[0.25, -1.5]] * 3
    res = run_tool(domain_env, 'echo', '/joint_states', '--field', 'position[1]', '--once',
                   '--timeout', '20')
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip().splitlines() == ['-1.5', '---']


def test_echo_matches_publisher_qos(domain_env, talker):
    """A reliable subscription would never match the best-effort publisher, and a volatile one
    would never get the message latched before it started."""
    import yaml
    res = run_tool(domain_env, 'echo', '/best_effort', '--once', '--timeout', '20')
    assert res.returncode == 0, res.stderr
    assert yaml.safe_load(res.stdout.split('---\n')[0])['data'][0] == 3.5
    res = run_tool(domain_env, 'echo', '/latched', '--once', '--timeout', '20')
    assert res.returncode == 0, res.stderr
    assert yaml.safe_load(res.stdout.split('---\n')[0]) == {'data': 'latched hello'}


def test_hz_reports_rate_and_jitter(domain_env, talker):
    res = run_tool(domain_env, 'hz', '/joint_states', '--duration', '3', '--window', '50')
    assert res.returncode == 0, res.stderr
    rates = [float(x) for x in re.findall(r'^average rate: ([0-9.]+)$', res.stdout, re.M)]
    assert rates, res.stdout
    assert 30.0 < rates[-1] < 70.0, res.stdout  # talker publishes at 50 Hz
    m = re.findall(r'min: ([0-9.]+)s max: ([0-9.]+)s std dev: ([0-9.]+)s window: (\d+)', res.stdout)
    assert m, res.stdout
    mn, mx, std, window = (float(v) for v in m[-1])
    assert 0 < mn <= 1 / rates[-1] <= mx
    assert std >= 0
    assert window == 50  # the window is full after 1 s at 50 Hz


def test_info_counts_and_verbose_qos(domain_env, talker):
    res = run_tool(domain_env, 'info', '/joint_states')
    assert res.returncode == 0, res.stderr
    assert res.stdout.splitlines() == ['Type: sensor_msgs/msg/JointState',
                                       'Publisher count: 1', 'Subscription count: 0']
    res = run_tool(domain_env, 'info', '/best_effort', '--verbose')
    assert res.returncode == 0, res.stderr
    out = res.stdout
    assert 'Publisher count: 1' in out and 'Subscription count: 0' in out
    assert 'Node name: talker' in out
    assert 'Endpoint type: PUBLISHER' in out
    assert 'Reliability: BEST_EFFORT' in out
    res = run_tool(domain_env, 'info', '/latched', '-v')
    assert res.returncode == 0, res.stderr
    assert 'Durability: TRANSIENT_LOCAL' in res.stdout and 'Reliability: RELIABLE' in res.stdout


def test_unknown_topic_is_one_line_error(domain_env, talker):
    for cmd in (['echo', '/no_such_topic', '--once'], ['hz', '/no_such_topic', '--duration', '1'],
                ['info', '/no_such_topic']):
        res = run_tool(domain_env, *cmd, '--discovery-timeout', '1.5')
        assert_one_line_error(res, 'unknown topic /no_such_topic')


def test_bad_field_is_one_line_error(domain_env, talker):
    res = run_tool(domain_env, 'echo', '/joint_states', '--field', 'nope', '--once')
    assert_one_line_error(res, "no field 'nope'")


def test_echo_timeout_is_one_line_error(domain_env, talker):
    # /latched has one message; asking for 2 must time out, not hang
    res = run_tool(domain_env, 'echo', '/latched', '--count', '2', '--timeout', '5')
    assert_one_line_error(res, 'received 1 of 2 message(s) on /latched within 5 s')


@pytest.mark.parametrize('drop, value, needle', [
    ('ROS_DOMAIN_ID', None, 'ROS_DOMAIN_ID is not set'),
    ('ROS_DOMAIN_ID', '0', 'ROS_DOMAIN_ID'),
    ('ROS_AUTOMATIC_DISCOVERY_RANGE', None, 'must be LOCALHOST'),
])
def test_refuses_default_domain_and_non_loopback(domain_env, drop, value, needle):
    env = dict(domain_env)
    env.pop(drop)
    if value is not None:
        env[drop] = value
    res = run_tool(env, 'list', timeout=30)
    assert_one_line_error(res, needle, 'ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST')
    assert res.stdout == ''


def test_usage_error_is_one_line(domain_env):
    res = run_tool(domain_env, 'echo', timeout=30)
    assert_one_line_error(res)


TRIES = 8


def test_hand_started_node_is_listed_every_time_without_profile_variables(domain_env, tmp_path):
    """A node and the tool started with no Fast DDS variable, as the README starts them: both
    apply the project's profile themselves, and the node is found on every try."""
    env = {k: v for k, v in domain_env.items()
           if k not in ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')}
    log = open(tmp_path / 'ctl.log', 'wb')
    node = subprocess.Popen([sys.executable, '-m', 'robot_control.nodes.computed_torque_controller',
                             '--ros-args',
                             '--params-file', str(REPO / 'config' / 'lecture_2r.yaml')], env=env, cwd=REPO,
                            stdout=log, stderr=subprocess.STDOUT)
    try:
        # up first: a node still importing is not there to find (a first try missed it beside two
        # CPU hogs, L23); a first listing also shows both applied the profile themselves
        deadline = time.monotonic() + 60.0
        while '/effort_controller/commands' not in run_tool(env, 'list').stdout:
            assert node.poll() is None and time.monotonic() < deadline, (tmp_path / 'ctl.log').read_text()
        # Every tool process discovers the node on its own: 8 of 8, four at a time.
        with ThreadPoolExecutor(max_workers=4) as pool:
            results = list(pool.map(lambda _: run_tool(env, 'list'), range(TRIES)))
        missed = [r for r in results if '/effort_controller/commands' not in r.stdout]
        assert not missed, (len(missed), missed[0].stdout, missed[0].stderr)
    finally:
        node.terminate()
        node.wait(timeout=15)
        log.close()

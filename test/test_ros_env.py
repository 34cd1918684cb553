"""Unit tests of robot_control.ros.env (no DDS: nothing here creates a participant)."""
import fcntl
import os
import socket
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from robot_control.ros import env as ros_env

REPO = Path(__file__).resolve().parents[1]


# -- allocate_domain_id ------------------------------------------------------------------------

def test_allocate_gives_distinct_locked_ids(tmp_path):
    a = ros_env.allocate_domain_id(tmp_path)
    b = ros_env.allocate_domain_id(tmp_path)
    try:
        assert a != b
        for d in (a, b):
            assert 1 <= d <= 101
            with open(tmp_path / f'{d}.lock') as f:  # held: another open file cannot lock it
                with pytest.raises(BlockingIOError):
                    fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            assert (tmp_path / f'{d}.lock').read_text().strip() == str(os.getpid())
    finally:
        ros_env.release_domain_id(a)
        ros_env.release_domain_id(b)
    with open(tmp_path / f'{a}.lock') as f:  # released: lockable again
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)


def test_allocate_skips_ids_locked_by_another_process(tmp_path):
    code = ('import sys, time; sys.path.insert(0, sys.argv[1]); from robot_control.ros import env as ros_env;'
            'print(ros_env.allocate_domain_id(sys.argv[2]), flush=True); time.sleep(30)')
    other = subprocess.Popen([sys.executable, '-c', code, str(REPO), str(tmp_path)],
                             stdout=subprocess.PIPE, text=True)
    try:
        theirs = int(other.stdout.readline())
        mine = [ros_env.allocate_domain_id(tmp_path) for _ in range(5)]
        try:
            assert theirs not in mine
        finally:
            for d in mine:
                ros_env.release_domain_id(d)
    finally:
        other.kill()
        other.wait(timeout=10)
    # the lock died with the process, the id is free again
    with open(tmp_path / f'{theirs}.lock') as f:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)


def test_allocate_skips_domains_with_bound_rtps_ports(tmp_path, monkeypatch):
    # pretend every domain but one has a participant; then that one is the only choice
    free = next(d for d in range(42, 102) if d not in ros_env._held_locks)
    busy = {7400 + 250 * d + 10 for d in range(1, 102) if d != free}
    monkeypatch.setattr(ros_env, '_bound_udp_ports', lambda: busy)
    d = ros_env.allocate_domain_id(tmp_path)
    ros_env.release_domain_id(d)
    assert d == free
    busy.add(7400 + 250 * free + 11)
    with pytest.raises(RuntimeError, match='no free ROS domain id'):
        ros_env.allocate_domain_id(tmp_path)


def test_a_released_domain_cools_down_before_it_is_taken_again(tmp_path, monkeypatch):
    monkeypatch.setattr(ros_env, '_released', {})   # (the other tests' releases)
    a = ros_env.allocate_domain_id(tmp_path)
    ros_env.release_domain_id(a)
    b = ros_env.allocate_domain_id(tmp_path)   # the same start offset (pid): a would come first
    ros_env.release_domain_id(b)
    assert b != a
    clock = ros_env.time.monotonic() + ros_env.DOMAIN_COOLDOWN_S + 1.0
    wall = ros_env.time.time() + ros_env.DOMAIN_COOLDOWN_S + 1.0
    monkeypatch.setattr(ros_env.time, 'monotonic', lambda: clock)
    monkeypatch.setattr(ros_env.time, 'time', lambda: wall)
    c = ros_env.allocate_domain_id(tmp_path)   # cooled down: the first in order again
    ros_env.release_domain_id(c)
    assert c == a


def test_a_domain_another_process_released_cools_down_too(tmp_path, monkeypatch):
    """Another process's release is in the lock file: the id is taken only after the cooldown
    (a two-host test's root sniffer caught a packet to the domain another worker had just
    released), or when no other id is free."""
    monkeypatch.setattr(ros_env, '_released', {})
    a = ros_env.allocate_domain_id(tmp_path)
    ros_env.release_domain_id(a)
    monkeypatch.setattr(ros_env, '_released', {})   # as if another process had released it
    assert (tmp_path / f'{a}.lock').read_text().startswith('released ')
    b = ros_env.allocate_domain_id(tmp_path)
    ros_env.release_domain_id(b)
    assert b != a
    monkeypatch.setattr(ros_env, 'DOMAIN_ID_RANGE', range(a, a + 1))   # the only id: taken anyway
    monkeypatch.setattr(ros_env, '_released', {})
    c = ros_env.allocate_domain_id(tmp_path)
    ros_env.release_domain_id(c)
    assert c == a


def test_domain_in_use_sees_a_real_bound_socket():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(('127.0.0.1', 0))
        port = s.getsockname()[1]
        if not 7400 <= port < 7400 + 250 * 233:
            pytest.skip(f'ephemeral port {port} outside the RTPS range')
        d = (port - 7400) // 250
        assert ros_env.domain_in_use(d)
        assert port in ros_env._bound_udp_ports()


# -- ros_environment ---------------------------------------------------------------------------

def test_ros_environment_sets_loopback_private_domain():
    base = {'PATH': '/usr/bin', 'ROS_LOCALHOST_ONLY': '1', 'ROS_STATIC_PEERS': '10.0.0.7',
            'ROS_DISCOVERY_SERVER': '10.0.0.1:11811', 'ROS_DOMAIN_ID': '0',
            'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET', '_ROS_WHEELS_BOOTSTRAP_COMPLETE': '1',
            'AMENT_PREFIX_PATH': '/opt/other', 'LD_LIBRARY_PATH': '/opt/lib'}
    env = ros_env.ros_environment(57, base)
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert env['ROS_DOMAIN_ID'] == '57'
    assert env['RMW_IMPLEMENTATION'] == 'rmw_fastrtps_cpp'
    assert env['PATH'] == '/usr/bin'
    for dropped in ('ROS_LOCALHOST_ONLY', 'ROS_STATIC_PEERS', 'ROS_DISCOVERY_SERVER',
                    '_ROS_WHEELS_BOOTSTRAP_COMPLETE'):
        assert dropped not in env
    assert env['FASTRTPS_DEFAULT_PROFILES_FILE'] == str(ros_env.profile_path())
    assert env['FASTDDS_DEFAULT_PROFILES_FILE'] == env['FASTRTPS_DEFAULT_PROFILES_FILE']
    assert env['AMENT_PREFIX_PATH'].split(os.pathsep) == [sys.prefix, '/opt/other']
    ld = env['LD_LIBRARY_PATH'].split(os.pathsep)
    assert ld[-1] == '/opt/lib' and os.path.join(sys.prefix, 'lib') in ld
    assert env['PYTHONUNBUFFERED'] == '1'
    assert env['RCUTILS_COLORIZED_OUTPUT'] == '0'
    assert '\n' not in env['RCUTILS_CONSOLE_OUTPUT_FORMAT']
    assert '{message}' in env['RCUTILS_CONSOLE_OUTPUT_FORMAT']
    assert ros_env.check_loopback(env) == []
    assert base['ROS_DOMAIN_ID'] == '0'  # the base mapping is not modified


def test_ros_environment_defaults_to_os_environ(monkeypatch):
    monkeypatch.setenv('ROBOT_CONTROL_TEST_MARKER', 'x')
    env = ros_env.ros_environment(12)
    assert env['ROBOT_CONTROL_TEST_MARKER'] == 'x'
    assert env['AMENT_PREFIX_PATH'].split(os.pathsep).count(sys.prefix) == 1


@pytest.mark.parametrize('bad', [0, -1, 233, 'abc', ''])
def test_ros_environment_rejects_bad_domain(bad):
    with pytest.raises(ValueError):
        ros_env.ros_environment(bad, {})


def test_child_with_ros_environment_bootstraps_and_finds_interfaces():
    """A child started with a minimal base env (no LD_LIBRARY_PATH) must still import rclpy:
    the dropped bootstrap flag makes the wheels' .pth re-exec it with the library path."""
    env = ros_env.ros_environment(57, {'PATH': os.environ.get('PATH', '/usr/bin')})
    env.pop('LD_LIBRARY_PATH')
    code = ('import os, rclpy, std_msgs.msg; from ament_index_python.packages import '
            'get_package_share_directory as g; print(os.environ["_ROS_WHEELS_BOOTSTRAP_COMPLETE"],'
            ' g("std_msgs"))')
    res = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 0, res.stderr
    flag, share = res.stdout.split()
    assert flag == '1'
    assert share == os.path.join(sys.prefix, 'share', 'std_msgs')


def test_inherited_bootstrap_flag_without_library_path_breaks_rclpy():
    """Why ros_environment drops the flag: keeping it without a matching LD_LIBRARY_PATH fails."""
    env = {'PATH': os.environ.get('PATH', '/usr/bin'), '_ROS_WHEELS_BOOTSTRAP_COMPLETE': '1'}
    res = subprocess.run([sys.executable, '-c', 'import rclpy._rclpy_pybind11'], env=env,
                         capture_output=True, text=True, timeout=60)
    assert res.returncode != 0
    assert 'cannot open shared object file' in res.stderr


# -- profile_path / the profile --------------------------------------------------------------

def test_profile_path_finds_source_tree_profile():
    assert ros_env.profile_path() == REPO / 'config' / 'fastdds_profile.xml'


def test_profile_path_finds_installed_profile(tmp_path, monkeypatch):
    installed = tmp_path / 'share' / 'robot_control' / 'config' / 'fastdds_profile.xml'
    installed.parent.mkdir(parents=True)
    installed.write_text('<profiles/>')
    from robot_control.params import files as params_files  # where the lookup lives
    fake_pkg = tmp_path / 'site' / 'robot_control' / 'params' / 'files.py'  # no config/ beside it
    monkeypatch.setattr(params_files, '__file__', str(fake_pkg))
    monkeypatch.setattr(sys, 'prefix', str(tmp_path))
    assert ros_env.profile_path() == installed
    monkeypatch.setattr(sys, 'prefix', str(tmp_path / 'nowhere'))
    monkeypatch.setenv('AMENT_PREFIX_PATH', f'/nonexistent{os.pathsep}{tmp_path}')
    assert ros_env.profile_path() == installed
    monkeypatch.setenv('AMENT_PREFIX_PATH', '/nonexistent')
    with pytest.raises(FileNotFoundError):
        ros_env.profile_path()


def test_profile_keeps_discovery_on_loopback():
    ns = {'p': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
    root = ET.parse(ros_env.profile_path()).getroot()
    part = root.find("p:participant[@is_default_profile='true']", ns)
    assert part is not None
    rtps = part.find('p:rtps', ns)
    # nothing that would add multicast or remote peers
    for tag in ('metatrafficMulticastLocatorList', 'initialPeersList', 'defaultMulticastLocatorList',
                'metatrafficUnicastLocatorList', 'defaultUnicastLocatorList'):
        assert rtps.find(f'.//p:{tag}', ns) is None, tag
    assert rtps.findtext('p:useBuiltinTransports', namespaces=ns) == 'false'
    used = [t.text for t in rtps.findall('p:userTransports/p:transport_id', ns)]
    descriptors = {d.findtext('p:transport_id', namespaces=ns): d
                   for d in root.findall('p:transport_descriptors/p:transport_descriptor', ns)}
    assert used and set(used) <= set(descriptors)
    for tid in used:
        d = descriptors[tid]
        if d.findtext('p:type', namespaces=ns) == 'UDPv4':
            assert [a.text for a in d.findall('p:interfaceWhiteList/p:address', ns)] == ['127.0.0.1']
    ann = rtps.find('p:builtin/p:discovery_config/p:initialAnnouncements', ns)
    assert int(ann.findtext('p:count', namespaces=ns)) >= 10


# -- require_loopback --------------------------------------------------------------------------

GOOD = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_DOMAIN_ID': '57'}


def test_require_loopback_accepts_private_localhost():
    ros_env.require_loopback(GOOD)
    ros_env.require_loopback({**GOOD, 'ROS_STATIC_PEERS': '127.0.0.1;localhost'})


@pytest.mark.parametrize('override, needle', [
    ({'ROS_DOMAIN_ID': None}, 'ROS_DOMAIN_ID is not set'),
    ({'ROS_DOMAIN_ID': '0'}, 'ROS_DOMAIN_ID'),
    ({'ROS_DOMAIN_ID': ' '}, 'ROS_DOMAIN_ID is not set'),
    ({'ROS_DOMAIN_ID': 'x'}, 'must be an integer'),
    ({'ROS_AUTOMATIC_DISCOVERY_RANGE': None}, 'must be LOCALHOST'),
    ({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}, 'must be LOCALHOST'),
    ({'ROS_STATIC_PEERS': '192.168.1.5'}, 'non-loopback'),
    ({'ROS_DISCOVERY_SERVER': '127.0.0.1:11811'}, 'ROS_DISCOVERY_SERVER'),
])
def test_require_loopback_refuses(override, needle):
    env = dict(GOOD)
    for k, v in override.items():
        if v is None:
            env.pop(k)
        else:
            env[k] = v
    with pytest.raises(RuntimeError, match=needle):
        ros_env.require_loopback(env)


def test_require_loopback_reads_process_env(monkeypatch):
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    monkeypatch.setenv('ROS_DOMAIN_ID', '33')
    ros_env.require_loopback()
    monkeypatch.delenv('ROS_DOMAIN_ID')
    with pytest.raises(RuntimeError):
        ros_env.require_loopback()


def test_module_does_not_import_rclpy():
    code = ('import sys; sys.path.insert(0, sys.argv[1]); import robot_control.ros.env; '
            'print("rclpy" in sys.modules)')
    res = subprocess.run([sys.executable, '-c', code, str(REPO)], capture_output=True, text=True,
                         timeout=60)
    assert res.stdout.strip() == 'False', res.stderr


def test_profile_is_used_by_default_but_never_over_the_users() -> None:
    from robot_control.ros.env import profile_path, use_profile_by_default
    env: dict[str, str] = {}
    assert use_profile_by_default(env) == str(profile_path())
    assert (env['FASTRTPS_DEFAULT_PROFILES_FILE'] == env['FASTDDS_DEFAULT_PROFILES_FILE']
            == str(profile_path()))
    mine = {'FASTRTPS_DEFAULT_PROFILES_FILE': '/etc/my_profile.xml'}
    assert use_profile_by_default(mine) is None
    assert mine == {'FASTRTPS_DEFAULT_PROFILES_FILE': '/etc/my_profile.xml'}


# -- opt-in networking -------------------------------------------------------------------------

NET = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET', 'ROS_DOMAIN_ID': '57', 'ROBOT_CONTROL_ALLOW_NETWORK': '1'}


def test_wide_settings_are_refused_without_the_opt_in_and_say_how():
    with pytest.raises(RuntimeError, match='ROBOT_CONTROL_ALLOW_NETWORK=1') as exc:
        ros_env.require_loopback({**NET, 'ROBOT_CONTROL_ALLOW_NETWORK': '0'})
    assert '\n' not in str(exc.value) and 'must be LOCALHOST' in str(exc.value)
    assert not ros_env.network_allowed({'ROBOT_CONTROL_ALLOW_NETWORK': 'no'})


@pytest.mark.parametrize('override, needles', [
    ({}, ['range SUBNET', 'domain 57', 'static peers none']),
    ({'ROS_AUTOMATIC_DISCOVERY_RANGE': None}, ['range SUBNET (unset', 'domain 57']),
    ({'ROS_DOMAIN_ID': '0'}, ['domain 0, the shared default domain']),
    ({'ROS_DOMAIN_ID': None}, ['domain 0 (unset), the shared default']),
    ({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_STATIC_PEERS': '192.168.1.5;10.0.0.7'},
     ['range LOCALHOST', 'static peers 192.168.1.5;10.0.0.7']),
])
def test_opted_in_wide_settings_are_accepted_with_one_warning_line(override, needles):
    env = dict(NET)
    for k, v in override.items():
        if v is None:
            env.pop(k)
        else:
            env[k] = v
    said: list[str] = []
    line = ros_env.require_loopback(env, warn=said.append)
    assert said == [line] and '\n' not in line
    assert 'network discovery allowed (ROBOT_CONTROL_ALLOW_NETWORK=1)' in line
    for needle in needles:
        assert needle in line, line
    names = [n for n, _ in ros_env.interface_addresses()]
    assert 'lo' in names and 'interfaces lo 127.0.0.1' in line  # the interfaces it may use, by name


def test_opt_in_still_refuses_malformed_values_and_discovery_servers():
    for bad, needle in (({'ROS_DOMAIN_ID': 'x'}, 'must be an integer'), ({'ROS_DOMAIN_ID': '233'}, '1..232'),
                        ({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'WORLD'}, 'expected LOCALHOST, SUBNET'),
                        ({'ROS_DISCOVERY_SERVER': '10.0.0.1:11811'}, 'ROS_DISCOVERY_SERVER')):
        with pytest.raises(RuntimeError, match=needle):
            ros_env.require_loopback({**NET, **bad}, warn=lambda m: None)


def test_loopback_env_with_the_opt_in_says_nothing():
    said: list[str] = []
    assert ros_env.require_loopback({**GOOD, 'ROBOT_CONTROL_ALLOW_NETWORK': '1'}, warn=said.append) is None
    assert said == []


def test_ros_environment_with_allow_network_keeps_the_users_range_peers_and_domain_0():
    base = {'PATH': '/usr/bin', 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET', 'ROS_STATIC_PEERS': '10.0.0.7'}
    env = ros_env.ros_environment(0, base, allow_network=True)
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET' and env['ROS_STATIC_PEERS'] == '10.0.0.7'
    assert env['ROS_DOMAIN_ID'] == '0' and env['ROBOT_CONTROL_ALLOW_NETWORK'] == '1'
    net = str(ros_env.profile_path('fastdds_profile_network.xml'))
    assert env['FASTRTPS_DEFAULT_PROFILES_FILE'] == env['FASTDDS_DEFAULT_PROFILES_FILE'] == net
    ros_env.require_loopback(env, warn=lambda m: None)  # what the nodes will accept
    # unset range: SUBNET (ROS's default: that is what allowing the network means)
    assert ros_env.ros_environment(5, {}, allow_network=True)['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'
    # the user's own profile is kept; LOCALHOST stays on the loopback profile
    mine = ros_env.ros_environment(5, {**base, 'FASTRTPS_DEFAULT_PROFILES_FILE': '/etc/p.xml'},
                                   allow_network=True)
    assert mine['FASTRTPS_DEFAULT_PROFILES_FILE'] == '/etc/p.xml'
    local = ros_env.ros_environment(5, {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}, allow_network=True)
    assert local['FASTRTPS_DEFAULT_PROFILES_FILE'] == str(ros_env.profile_path())
    # without the opt-in nothing of it survives, and the opt-in variable is dropped too
    plain = ros_env.ros_environment(5, {**base, 'ROBOT_CONTROL_ALLOW_NETWORK': '1'})
    assert plain['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST' and 'ROS_STATIC_PEERS' not in plain
    assert 'ROBOT_CONTROL_ALLOW_NETWORK' not in plain
    with pytest.raises(ValueError, match='--allow-network'):
        ros_env.ros_environment(0, base)


def test_hand_started_node_allowed_on_the_network_gets_the_network_profile():
    env = dict(NET)
    assert ros_env.use_profile_by_default(env) == str(ros_env.profile_path('fastdds_profile_network.xml'))
    env = {**GOOD, 'ROBOT_CONTROL_ALLOW_NETWORK': '1'}
    assert ros_env.use_profile_by_default(env) == str(ros_env.profile_path())
    env = {**NET, 'ROBOT_CONTROL_ALLOW_NETWORK': ''}  # refused anyway by require_loopback
    assert ros_env.use_profile_by_default(env) == str(ros_env.profile_path())


def test_network_profile_is_udp_only_without_shared_memory():
    ns = {'p': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
    root = ET.parse(ros_env.profile_path('fastdds_profile_network.xml')).getroot()
    rtps = root.find("p:participant[@is_default_profile='true']/p:rtps", ns)
    assert rtps.findtext('p:useBuiltinTransports', namespaces=ns) == 'false'
    used = [t.text for t in rtps.findall('p:userTransports/p:transport_id', ns)]
    types = {d.findtext('p:transport_id', namespaces=ns): d.findtext('p:type', namespaces=ns)
             for d in root.findall('p:transport_descriptors/p:transport_descriptor', ns)}
    assert used and [types[t] for t in used] == ['UDPv4'] * len(used)
    assert root.find('.//p:interfaceWhiteList', ns) is None  # every interface: the point of it
    for tag in ('initialPeersList', 'metatrafficUnicastLocatorList', 'defaultUnicastLocatorList'):
        assert rtps.find(f'.//p:{tag}', ns) is None, tag


def test_ignored_settings_name_what_a_loopback_run_overrides():
    assert ros_env.ignored_settings(GOOD) == []
    assert ros_env.ignored_settings({'ROS_LOCALHOST_ONLY': '1', 'ROS_STATIC_PEERS': '127.0.0.1'}) == []
    assert ros_env.ignored_settings({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET',
                                     'ROS_STATIC_PEERS': '10.0.0.7',
                                     'ROS_DISCOVERY_SERVER': 'x:1'}) == [
        'ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET', 'ROS_STATIC_PEERS=10.0.0.7', 'ROS_DISCOVERY_SERVER=x:1']


def test_cli_allow_network_flag_and_domain_0(monkeypatch):
    from robot_control.cli import main as cli
    from robot_control.core.validation import ConfigError
    a = cli.build_parser().parse_args(['run', 'config/lecture_2r.yaml', '--allow-network', '--domain-id',
                                       '0'])
    assert a.allow_network and cli._domain(a.domain_id, a.allow_network) == 0
    assert not cli.build_parser().parse_args(['run', 'config/lecture_2r.yaml']).allow_network
    with pytest.raises(ConfigError, match='--domain-id: .*--allow-network'):
        cli._domain(0)
    monkeypatch.setenv('ROS_DOMAIN_ID', '0')
    assert cli._domain(None, True) == 0
    with pytest.raises(ConfigError, match='ROS_DOMAIN_ID'):
        cli._domain(None)


def test_cli_says_in_one_line_that_wide_settings_are_ignored(monkeypatch, capsys):
    from robot_control.cli import main as cli
    from robot_control.launch import runner

    def fake_run(opts):
        opts.on_start(41)
        raise runner.RunError('stop here')
    monkeypatch.setattr(runner, 'run', fake_run)
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'SUBNET')
    monkeypatch.delenv('ROS_DOMAIN_ID', raising=False)
    assert cli.main(['run', 'config/lecture_2r.yaml']) == 1
    err = capsys.readouterr().err.splitlines()
    assert err[0] == ('robot-control run: ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET ignored: '
                      'the nodes stay on this host (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST); '
                      'pass --allow-network to use the network')
    assert 'ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST robot-control topic list' in err[1]
    assert cli.main(['run', 'config/lecture_2r.yaml', '--allow-network']) == 1
    err = capsys.readouterr().err.splitlines()
    assert err[0] == 'robot-control run: domain 41, discovery range SUBNET'
    assert 'network discovery allowed' in err[1] and 'range SUBNET' in err[1] and 'domain 41' in err[1]


@pytest.mark.parametrize('name', ['fastdds_profile.xml', 'fastdds_profile_network.xml'])
def test_reliable_writers_heartbeat_every_tenth_of_a_second(name):
    # a lost sample is re-sent only after the next heartbeat: Fast DDS's 3 s default stalled lockstep runs
    ns = {'p': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
    root = ET.parse(ros_env.profile_path(name)).getroot()
    hb = root.find("p:data_writer[@is_default_profile='true']/p:times/p:heartbeatPeriod", ns)
    assert hb is not None
    assert int(hb.findtext('p:sec', namespaces=ns)) + int(hb.findtext('p:nanosec',
                                                                      namespaces=ns)) * 1e-9 == 0.1


def test_stale_fast_dds_segments_go_and_live_or_new_ones_stay(tmp_path: Path) -> None:
    import fcntl
    import os
    import time

    from robot_control.ros.env import remove_stale_shm_segments
    old = time.time() - 3600

    def segment(name: str, age: float) -> Path:
        for path in (tmp_path / name, tmp_path / f'{name}_el'):
            path.write_bytes(b'')
            os.utime(path, (age, age))
        return tmp_path / f'{name}_el'

    segment('fastrtps_00000000000000aa', old)                     # its process died: goes
    live = open(segment('fastrtps_00000000000000bb', old), 'ab')  # noqa: SIM115 - held below
    fcntl.flock(live, fcntl.LOCK_EX)                               # as its live process holds it
    segment('fastrtps_00000000000000cc', time.time())              # being created: stays
    (tmp_path / 'fastrtps_port7411').write_bytes(b'')              # a port: not a segment
    try:
        assert remove_stale_shm_segments(60.0, tmp_path) == 1
    finally:
        live.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        'fastrtps_00000000000000bb', 'fastrtps_00000000000000bb_el', 'fastrtps_00000000000000cc',
        'fastrtps_00000000000000cc_el', 'fastrtps_port7411']

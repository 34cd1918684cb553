"""Unusable inputs give one-line BagErrors; bag_info/format_info match ros2 bag info."""
from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from robot_control.bag import BagError, BagReader, BagWriter, QosProfile, bag_info, format_info, reindex

JS = 'sensor_msgs/msg/JointState'


def small_bag(path: Path, n: int = 4) -> Path:
    msg = JointState()
    msg.name = ['a']
    msg.position = [1.0]
    msg.velocity = [2.0]
    msg.effort = [3.0]
    with BagWriter(path, max_chunk_age_s=None) as bag:
        bag.add_topic('/js', JS, QosProfile(reliability='best_effort', depth=3))
        bag.add_topic('/idle', JS)
        for i in range(n):
            bag.write('/js', serialize_message(msg), 1_700_000_000_000_000_000 + i * 250_000_000)
    return path


def _make_bad(tmp_path: Path, kind: str) -> tuple[Path, str]:
    if kind == 'missing':
        return tmp_path / 'nope', 'no such file'
    if kind == 'empty_dir':
        (tmp_path / 'd').mkdir()
        return tmp_path / 'd', 'not a rosbag2 bag'
    if kind == 'dir_with_other_files':
        (tmp_path / 'd').mkdir()
        (tmp_path / 'd' / 'notes.txt').write_text('hello')
        return tmp_path / 'd', 'not a rosbag2 bag'
    if kind == 'empty_file':
        (tmp_path / 'e.mcap').write_bytes(b'')
        return tmp_path / 'e.mcap', 'empty file'
    if kind == 'text_file':
        (tmp_path / 't.mcap').write_text('definitely not mcap\n' * 10)
        return tmp_path / 't.mcap', 'not an MCAP file'
    if kind == 'magic_only':
        (tmp_path / 'm.mcap').write_bytes(b'\x89MCAP0\r\n')
        return tmp_path / 'm.mcap', 'truncated'
    if kind == 'half_magic':
        (tmp_path / 'h.mcap').write_bytes(b'\x89MC')
        return tmp_path / 'h.mcap', 'truncated'
    if kind == 'garbage_after_magic':
        (tmp_path / 'g.mcap').write_bytes(b'\x89MCAP0\r\n' + b'\x05' * 64)
        return tmp_path / 'g.mcap', 'first record is not a header'
    if kind == 'listed_file_missing':
        bag = small_bag(tmp_path / 'b')
        (bag / 'b_0.mcap').unlink()
        return bag, 'listed in metadata.yaml is missing'
    if kind == 'sqlite_bag':
        (tmp_path / 's').mkdir()
        (tmp_path / 's' / 'metadata.yaml').write_text(yaml.safe_dump(
            {'rosbag2_bagfile_information': {'storage_identifier': 'sqlite3',
                                             'relative_file_paths': ['s_0.db3']}}))
        return tmp_path / 's', "storage 'sqlite3' is not supported"
    raise AssertionError(kind)


BAD = ['missing', 'empty_dir', 'dir_with_other_files', 'empty_file', 'text_file', 'magic_only',
       'half_magic', 'garbage_after_magic', 'listed_file_missing', 'sqlite_bag']


@pytest.mark.parametrize('kind', BAD)
def test_bad_inputs_raise_one_line_bag_error(tmp_path: Path, kind: str) -> None:
    path, needle = _make_bad(tmp_path, kind)
    for action in (BagReader, bag_info, reindex):
        with pytest.raises(BagError) as info:
            action(path)
        message = str(info.value)
        assert needle in message
        assert str(path) in message
        assert '\n' not in message
        assert isinstance(info.value, ValueError)


def test_broken_metadata_yaml_falls_back_to_files(tmp_path: Path) -> None:
    bag = small_bag(tmp_path / 'b')
    (bag / 'metadata.yaml').write_text(': : not yaml [')
    with BagReader(bag) as reader:
        assert reader.message_count == 4
        assert any('metadata.yaml' in w for w in reader.warnings)
    reindex(bag)
    assert yaml.safe_load((bag / 'metadata.yaml').read_text())[
        'rosbag2_bagfile_information']['message_count'] == 4


def test_bag_info_fields(tmp_path: Path) -> None:
    info = bag_info(small_bag(tmp_path / 'run'))
    assert info['files'] == ['run_0.mcap']
    assert info['storage_id'] == 'mcap' and info['ros_distro'] == 'jazzy'
    assert info['message_count'] == 4
    assert info['start_ns'] == 1_700_000_000_000_000_000
    assert info['end_ns'] == 1_700_000_000_750_000_000
    assert info['duration_ns'] == 750_000_000
    assert info['bag_size'] == (tmp_path / 'run' / 'run_0.mcap').stat().st_size
    assert info['indexed'] and info['complete'] and info['warnings'] == []
    topics = {t['name']: t for t in info['topics']}
    assert topics['/js']['count'] == 4 and topics['/idle']['count'] == 0
    assert topics['/js']['qos'][0]['reliability'] == 'best_effort'


def test_format_info_looks_like_ros2_bag_info(tmp_path: Path) -> None:
    text = format_info(bag_info(small_bag(tmp_path / 'run')))
    lines = text.splitlines()
    assert lines[0] == ''
    assert lines[1] == 'Files:             run_0.mcap'
    assert lines[2].startswith('Bag size:          ') and lines[2].endswith(' KiB')
    assert lines[3] == 'Storage id:        mcap'
    assert lines[4] == 'ROS Distro:        jazzy'
    assert lines[5] == 'Duration:          0.750000000s'
    assert lines[6].startswith('Start:             ')
    assert lines[6].endswith('.000000000 (1700000000.000000000)')
    assert lines[7].endswith('.750000000 (1700000000.750000000)')
    assert lines[8] == 'Messages:          4'
    assert lines[9] == ('Topic information: Topic: /js | Type: sensor_msgs/msg/JointState | '
                        'Count: 4 | Serialization Format: cdr')
    assert lines[10] == ' ' * 19 + '  QoS: best_effort, volatile, keep_last(3)'
    assert lines[11] == ' ' * 19 + ('Topic: /idle | Type: sensor_msgs/msg/JointState | '
                                    'Count: 0 | Serialization Format: cdr')
    assert 'Warning' not in text


def test_format_info_flags_unfinished_bag(tmp_path: Path) -> None:
    bag = small_bag(tmp_path / 'run')
    mcap = bag / 'run_0.mcap'
    mcap.write_bytes(mcap.read_bytes()[:-100])
    (bag / 'metadata.yaml').unlink()
    text = format_info(bag_info(bag))
    assert 'Messages:          4' in text
    assert 'run reindex' in text


def test_info_names_every_qos_field_it_can_read() -> None:
    from robot_control.bag.info import _qos
    inf = {'sec': 9223372036, 'nsec': 854775807}
    remote = {'history': 'unknown', 'depth': 0, 'reliability': 'reliable', 'durability': 'volatile',
              'deadline': inf, 'lifespan': inf, 'liveliness': 'automatic', 'liveliness_lease_duration': inf}
    assert _qos(remote) == 'reliable, volatile, history not advertised'
    set_ = dict(remote, history='keep_last', depth=5, deadline={'sec': 0, 'nsec': 5_000_000},
                liveliness='manual_by_topic', liveliness_lease_duration={'sec': 1, 'nsec': 0})
    assert _qos(set_) == ('reliable, volatile, keep_last(5), deadline 0.005 s, '
                          'liveliness manual_by_topic (lease 1 s)')

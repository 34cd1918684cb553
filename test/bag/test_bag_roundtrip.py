"""BagWriter -> BagReader / rosbags / mcap, and rosbags' Writer -> BagReader."""
from __future__ import annotations

import random
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from rclpy.serialization import serialize_message
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability
from rosbags.interfaces import QosTime as RbQosTime
from rosbags.rosbag2 import Reader as RbReader
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as RbWriter
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState

from robot_control.bag import (
    BagError,
    BagReader,
    BagWriter,
    QosProfile,
    QosTime,
    dump_qos_profiles,
    load_qos_profiles,
    message_definition,
    type_description_hash,
)
from robot_control.bag import writer as writer_module

JS = 'sensor_msgs/msg/JointState'
BEST_EFFORT = QosProfile(reliability='best_effort', depth=5,
                         deadline=QosTime(9223372036, 854775807), liveliness='automatic')


def joint_state(i: int) -> JointState:
    msg = JointState()
    msg.header.stamp.sec = 100 + i
    msg.header.stamp.nanosec = 7 * i
    msg.header.frame_id = f'base_{i}'
    msg.name = ['shoulder', 'elbow']
    msg.position = [0.5 * i, -0.25 * i]
    msg.velocity = [1.0 + i, 2.0 + i]
    msg.effort = [3.0 * i, 4.0]
    return msg


def write_sample(path: Path, n: int = 60, seed: int = 7, **kwargs: object
                 ) -> list[tuple[str, bytes, int, int]]:
    """Two topics, shuffled log times; returns what was written, in write order."""
    rng = random.Random(seed)
    written = []
    with BagWriter(path, max_chunk_age_s=None, **kwargs) as bag:  # type: ignore[arg-type]
        bag.add_topic('/joint_states', JS, QosProfile())
        bag.add_topic('/joint_cmd', JS, [BEST_EFFORT, QosProfile(durability='transient_local')])
        for i in range(n):
            topic = '/joint_states' if i % 3 else '/joint_cmd'
            log = 1_700_000_000_000_000_000 + rng.randrange(0, 10**9)
            data = serialize_message(joint_state(i))
            bag.write(topic, data, log, log - 1000)
            written.append((topic, data, log, log - 1000))
    return written


def test_round_trip_in_log_time_order(tmp_path: Path) -> None:
    written = write_sample(tmp_path / 'bag', chunk_size=1024)
    with BagReader(tmp_path / 'bag') as bag:
        assert bag.indexed and bag.complete and bag.warnings == []
        got = [(m.topic, m.data, m.log_time_ns, m.publish_time_ns) for m in bag.messages()]
        # Sorted by log time; equal times (none here) would keep file order.
        assert got == sorted(written, key=lambda w: w[2])
        assert {m.type_name for m in bag.messages()} == {JS}
        only = [m.data for m in bag.messages('/joint_cmd')]
        assert only == [w[1] for w in sorted(written, key=lambda w: w[2]) if w[0] == '/joint_cmd']
        assert bag.message_count == 60
        assert bag.topics['/joint_states'].count == 40
        assert bag.topics['/joint_cmd'].count == 20
        assert bag.topics['/joint_cmd'].qos == (BEST_EFFORT,
                                                QosProfile(durability='transient_local'))
        assert bag.topics['/joint_states'].definition == message_definition(JS)
        assert bag.start_time_ns == min(w[2] for w in written)
        assert bag.end_time_ns == max(w[2] for w in written)
        assert bag.ros_distro == 'jazzy'


@pytest.mark.parametrize('compression', ['zstd', 'lz4', None])
def test_bare_mcap_file_reads_without_metadata(tmp_path: Path, compression: str | None) -> None:
    written = write_sample(tmp_path / 'bag', n=10, compression=compression)
    mcap = tmp_path / 'bag' / 'bag_0.mcap'
    (tmp_path / 'bag' / 'metadata.yaml').unlink()
    with BagReader(mcap) as bag:
        assert [m.data for m in bag.messages()] == [w[1] for w in sorted(written,
                                                                          key=lambda w: w[2])]
        # QoS now comes from the channel metadata string.
        assert bag.topics['/joint_cmd'].qos[0] == BEST_EFFORT
    with BagReader(tmp_path / 'bag') as bag:  # directory without metadata.yaml
        assert bag.message_count == 10


def test_metadata_yaml_is_jazzy_format(tmp_path: Path) -> None:
    write_sample(tmp_path / 'run1', n=9, custom_data={'operator': 'ci'})
    info = yaml.safe_load((tmp_path / 'run1' / 'metadata.yaml').read_text())
    meta = info['rosbag2_bagfile_information']
    assert list(meta) == ['version', 'storage_identifier', 'duration', 'starting_time',
                          'message_count', 'topics_with_message_count', 'compression_format',
                          'compression_mode', 'relative_file_paths', 'files', 'custom_data',
                          'ros_distro']
    assert meta['version'] == 9
    assert meta['storage_identifier'] == 'mcap'
    assert meta['message_count'] == 9
    assert meta['relative_file_paths'] == ['run1_0.mcap']
    assert meta['files'][0]['path'] == 'run1_0.mcap'
    assert meta['files'][0]['message_count'] == 9
    assert meta['compression_format'] == '' and meta['compression_mode'] == ''
    assert meta['custom_data'] == {'operator': 'ci'}
    assert meta['ros_distro'] == 'jazzy'
    start = meta['starting_time']['nanoseconds_since_epoch']
    assert meta['files'][0]['starting_time']['nanoseconds_since_epoch'] == start
    topics = {t['topic_metadata']['name']: t for t in meta['topics_with_message_count']}
    assert topics['/joint_states']['message_count'] == 6
    tm = topics['/joint_cmd']['topic_metadata']
    assert tm['type'] == JS and tm['serialization_format'] == 'cdr'
    assert tm['type_description_hash'] == type_description_hash(JS)
    # Version 9: a list of mappings with policy names, not a YAML string of integers.
    assert tm['offered_qos_profiles'][0] == {
        'history': 'keep_last', 'depth': 5, 'reliability': 'best_effort',
        'durability': 'volatile', 'deadline': {'sec': 9223372036, 'nsec': 854775807},
        'lifespan': {'sec': 0, 'nsec': 0}, 'liveliness': 'automatic',
        'liveliness_lease_duration': {'sec': 0, 'nsec': 0},
        'avoid_ros_namespace_conventions': False}
    assert not list(tmp_path.glob('run1/*.tmp')) and not list(tmp_path.glob('run1/.*'))


def test_mcap_records_follow_rosbag2_storage_mcap(tmp_path: Path) -> None:
    write_sample(tmp_path / 'bag', n=12)
    with open(tmp_path / 'bag' / 'bag_0.mcap', 'rb') as fh:
        reader = make_reader(fh, validate_crcs=True)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == 12
        (schema,) = summary.schemas.values()
        assert (schema.name, schema.encoding) == (JS, 'ros2msg')
        assert schema.data.decode() == message_definition(JS)
        channels = {c.topic: c for c in summary.channels.values()}
        cmd = channels['/joint_cmd']
        assert cmd.message_encoding == 'cdr'
        assert cmd.metadata['topic_type_hash'] == type_description_hash(JS)
        assert load_qos_profiles(cmd.metadata['offered_qos_profiles']) == [
            BEST_EFFORT, QosProfile(durability='transient_local')]
        assert cmd.metadata['offered_qos_profiles'].startswith(
            '- history: keep_last\n  depth: 5\n  reliability: best_effort\n')
        records = [m for m in reader.iter_metadata() if m.name == 'rosbag2']
        # Written at open and at close, like rosbag2's SequentialWriter; the last is final.
        assert len(records) == 2
        final = yaml.safe_load(records[-1].metadata['serialized_metadata'])
        assert final['message_count'] == 12 and final['ros_distro'] == 'jazzy'
        assert yaml.safe_load(records[0].metadata['serialized_metadata'])['message_count'] == 0


def test_qos_yaml_round_trip_and_versions() -> None:
    profiles = [BEST_EFFORT, QosProfile(history='keep_all', durability='transient_local',
                                        avoid_ros_namespace_conventions=True)]
    text = dump_qos_profiles(profiles)
    assert not text.endswith('\n')
    assert load_qos_profiles(text) == profiles
    assert QosProfile.from_yaml(BEST_EFFORT.to_yaml()) == [BEST_EFFORT]
    assert dump_qos_profiles([]) == '[]' and load_qos_profiles('[]') == []
    # Version <= 8 bags stored rmw enum integers.
    v8 = ('- history: 1\n  depth: 5\n  reliability: 2\n  durability: 2\n'
          '  deadline:\n    sec: 9223372036\n    nsec: 854775807\n'
          '  lifespan:\n    sec: 0\n    nsec: 0\n  liveliness: 1\n'
          '  liveliness_lease_duration:\n    sec: 0\n    nsec: 0\n'
          '  avoid_ros_namespace_conventions: false')
    assert load_qos_profiles(v8) == [BEST_EFFORT]
    with pytest.raises(BagError):
        QosProfile(reliability='sometimes')
    with pytest.raises(BagError):
        load_qos_profiles('- {history: keep_last}')


def test_qos_from_rclpy_profile() -> None:
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy
    qos = QoSProfile(depth=3, reliability=ReliabilityPolicy.BEST_EFFORT,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL,
                     liveliness=LivelinessPolicy.AUTOMATIC,
                     deadline=Duration(seconds=1, nanoseconds=5))
    assert QosProfile.from_rclpy(qos) == QosProfile(
        depth=3, reliability='best_effort', durability='transient_local',
        liveliness='automatic', deadline=QosTime(1, 5))


def test_rosbags_reads_our_bag(tmp_path: Path) -> None:
    written = write_sample(tmp_path / 'bag', n=30, chunk_size=2048)
    store = get_typestore(Stores.ROS2_JAZZY)
    with RbReader(tmp_path / 'bag') as reader:
        assert reader.message_count == 30
        conns = {c.topic: c for c in reader.connections}
        assert conns['/joint_states'].msgtype == JS
        assert conns['/joint_states'].digest == type_description_hash(JS)
        assert conns['/joint_cmd'].ext.offered_qos_profiles[0] == Qos(
            QosHistory.KEEP_LAST, 5, QosReliability.BEST_EFFORT, QosDurability.VOLATILE,
            RbQosTime(9223372036, 854775807), RbQosTime(0, 0), QosLiveliness.AUTOMATIC,
            RbQosTime(0, 0), False)
        got = [(c.topic, t, raw) for c, t, raw in reader.messages()]
    expected = sorted(written, key=lambda w: w[2])
    assert [(w[0], w[2], w[1]) for w in expected] == [(g[0], g[1], bytes(g[2])) for g in got]
    # Deserialize one message and compare field values to what was serialized.
    index = next(i for i, w in enumerate(written) if w[0] == '/joint_cmd' and w[2] > 0)
    raw = next(g[2] for g in got if g[1] == written[index][2])
    msg = store.deserialize_cdr(raw, JS)
    ref = joint_state(index)
    assert msg.header.stamp.sec == ref.header.stamp.sec
    assert msg.header.stamp.nanosec == ref.header.stamp.nanosec
    assert msg.header.frame_id == ref.header.frame_id
    assert list(msg.name) == list(ref.name)
    assert list(msg.position) == list(ref.position)
    assert list(msg.velocity) == list(ref.velocity)
    assert list(msg.effort) == list(ref.effort)


def test_our_reader_reads_rosbags_bag(tmp_path: Path) -> None:
    store = get_typestore(Stores.ROS2_JAZZY)
    js_cls = store.types[JS]
    header = store.types['std_msgs/msg/Header']
    stamp = store.types['builtin_interfaces/msg/Time']
    import numpy as np
    rb_qos = Qos(QosHistory.KEEP_LAST, 7, QosReliability.RELIABLE,
                 QosDurability.TRANSIENT_LOCAL, RbQosTime(0, 0), RbQosTime(0, 0),
                 QosLiveliness.AUTOMATIC, RbQosTime(0, 0), False)
    written = []
    with RbWriter(tmp_path / 'rb', version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection('/js', JS, typestore=store, offered_qos_profiles=[rb_qos])
        other = writer.add_connection('/other', JS, typestore=store)
        for i in range(25):
            msg = js_cls(header=header(stamp=stamp(sec=i, nanosec=1), frame_id='f'),
                         name=['a'], position=np.array([float(i)]),
                         velocity=np.array([0.0]), effort=np.array([1.0]))
            raw = bytes(store.serialize_cdr(msg, JS))
            target = conn if i % 5 else other
            writer.write(target, 5_000 - i * 10, raw)  # decreasing log times
            written.append((target.topic, raw, 5_000 - i * 10))
    with BagReader(tmp_path / 'rb') as bag:
        assert bag.indexed
        assert bag.message_count == 25
        assert bag.topics['/js'].count == 20 and bag.topics['/other'].count == 5
        assert bag.topics['/js'].type == JS
        assert bag.topics['/js'].qos == (QosProfile(depth=7, durability='transient_local',
                                                    liveliness='automatic'),)
        assert bag.topics['/other'].qos == ()
        got = [(m.topic, m.data, m.log_time_ns) for m in bag.messages()]
        assert bag.ros_distro == 'rosbags'
    assert got == sorted(written, key=lambda w: w[2])


def test_split_bag_files_are_merged_in_time_order(tmp_path: Path) -> None:
    first = write_sample(tmp_path / 'a', n=20, seed=1)
    second = write_sample(tmp_path / 'b', n=20, seed=2)
    (tmp_path / 'b' / 'b_0.mcap').rename(tmp_path / 'a' / 'a_1.mcap')
    (tmp_path / 'a' / 'metadata.yaml').unlink()
    with BagReader(tmp_path / 'a') as bag:
        assert [p.name for p in bag.files] == ['a_0.mcap', 'a_1.mcap']
        times = [m.log_time_ns for m in bag.messages()]
        assert times == sorted(w[2] for w in first + second)
        assert bag.topics['/joint_states'].count == sum(
            1 for w in first + second if w[0] == '/joint_states')
        assert bag.message_count == 40


def test_flush_makes_messages_readable_while_writing(tmp_path: Path) -> None:
    bag = BagWriter(tmp_path / 'live', max_chunk_age_s=None)
    try:
        bag.add_topic('/js', JS)
        for i in range(5):
            bag.write('/js', serialize_message(joint_state(i)), 10 + i)
        bag.flush()
        bag.write('/js', serialize_message(joint_state(9)), 99)  # still in the open chunk
        with BagReader(tmp_path / 'live') as reader:
            assert not reader.indexed
            assert [m.log_time_ns for m in reader.messages()] == [10, 11, 12, 13, 14]
    finally:
        bag.close()
    with BagReader(tmp_path / 'live') as reader:
        assert reader.indexed and reader.message_count == 6


def test_chunk_closes_after_max_age(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    now = [1000.0]

    class FakeTime:
        @staticmethod
        def monotonic() -> float:
            return now[0]

    monkeypatch.setattr(writer_module, 'time', FakeTime)
    bag = BagWriter(tmp_path / 'aged', max_chunk_age_s=0.25)
    try:
        bag.add_topic('/js', JS)
        data = serialize_message(joint_state(1))
        bag.write('/js', data, 1)
        now[0] += 0.1
        bag.write('/js', data, 2)
        with BagReader(tmp_path / 'aged') as reader:
            assert reader.message_count == 0  # chunk younger than 0.25 s stays open
        now[0] += 0.2
        bag.write('/js', data, 3)  # 0.3 s after the chunk's first message: closes it
        with BagReader(tmp_path / 'aged') as reader:
            assert reader.message_count == 3
    finally:
        bag.close()


def test_writer_misuse_raises(tmp_path: Path) -> None:
    with BagWriter(tmp_path / 'w') as bag:
        bag.add_topic('/js', JS)
        with pytest.raises(BagError, match='already added'):
            bag.add_topic('/js', JS)
        with pytest.raises(BagError, match='not added'):
            bag.write('/nope', b'\x00\x01\x00\x00', 1)
        with pytest.raises(BagError, match='absolute'):
            bag.add_topic('relative', JS)
    with pytest.raises(BagError, match='closed'):
        bag.write('/js', b'\x00\x01\x00\x00', 1)
    bag.close()  # idempotent
    bag.flush()  # no-op once closed (a periodic flush timer may fire late)
    with pytest.raises(BagError, match='already exists'):
        BagWriter(tmp_path / 'w')


def test_exception_inside_context_still_finalizes(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError):
        with BagWriter(tmp_path / 'x') as bag:
            bag.add_topic('/js', JS)
            bag.write('/js', serialize_message(joint_state(0)), 5)
            raise RuntimeError('boom')
    with BagReader(tmp_path / 'x') as reader:
        assert reader.indexed and reader.message_count == 1
    assert (tmp_path / 'x' / 'metadata.yaml').is_file()


def test_empty_bag(tmp_path: Path) -> None:
    with BagWriter(tmp_path / 'e') as bag:
        bag.add_topic('/js', JS)
    meta = yaml.safe_load((tmp_path / 'e' / 'metadata.yaml').read_text())
    info = meta['rosbag2_bagfile_information']
    # rosbag2 leaves starting_time at nanoseconds::max() when nothing was recorded.
    assert info['starting_time']['nanoseconds_since_epoch'] == 2**63 - 1
    assert info['message_count'] == 0 and info['duration']['nanoseconds'] == 0
    with BagReader(tmp_path / 'e') as reader:
        assert reader.message_count == 0 and list(reader.messages()) == []
        assert reader.start_time_ns is None and reader.topics['/js'].count == 0
    with RbReader(tmp_path / 'e') as rb:
        assert rb.message_count == 0

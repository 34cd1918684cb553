"""Item 6: bag metadata is loaded with limits (safe tags, no aliases, size and depth
capped), and every error line of the bag tools is short."""
from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from mcap.writer import Writer
from support.corpus import BOMB, Corpus

from robot_control.bag import BagError, BagReader, UnsafeBagError, one_line, reindex
from robot_control.bag.reader import MESSAGE_MAX_CHARS, METADATA_MAX_BYTES, load_bag_yaml, load_metadata_yaml


def test_aliases_are_refused_before_expansion() -> None:
    with pytest.raises(UnsafeBagError, match='aliases'):
        load_bag_yaml(BOMB, 'metadata.yaml')
    assert load_bag_yaml('a: &x 1\nb: 2\n', 'm') == {'a': 1, 'b': 2}  # a bare anchor is harmless


def test_size_depth_and_tags_are_bounded() -> None:
    with pytest.raises(UnsafeBagError, match='MiB'):
        load_bag_yaml('#' * (METADATA_MAX_BYTES + 1), 'm')
    with pytest.raises(UnsafeBagError, match='deeper'):
        load_bag_yaml('[' * 10_000 + ']' * 10_000, 'm')  # would recurse until it crashed
    with pytest.raises(BagError):
        load_bag_yaml('!!python/object/apply:os.system ["true"]', 'm')  # safe tags only
    with pytest.raises(BagError, match='not valid YAML'):
        load_bag_yaml('a: [', 'm')


def test_oversized_metadata_is_not_even_read_whole(tmp_path: Path) -> None:
    meta = tmp_path / 'metadata.yaml'
    meta.write_bytes(b'#' * (METADATA_MAX_BYTES * 4))
    with pytest.raises(UnsafeBagError, match='more than'):
        load_metadata_yaml(meta)


def test_bomb_bag_is_refused_by_reader_and_reindex(corpus: Corpus) -> None:
    with pytest.raises(UnsafeBagError, match='aliases'):
        BagReader(corpus.bomb)
    with pytest.raises(UnsafeBagError):
        reindex(corpus.bomb)
    assert (corpus.bomb / 'metadata.yaml').read_text() == BOMB  # left as it was


def test_bomb_in_channel_metadata_only_loses_that_qos(tmp_path: Path) -> None:
    """YAML inside the MCAP file (QoS strings, the rosbag2 record) goes through the same
    loader: the bomb costs a warning, not the bag."""
    path = tmp_path / 'x.mcap'
    with open(path, 'wb') as fh:
        w = Writer(fh)
        w.start(profile='ros2', library='test')
        sid = w.register_schema('std_msgs/msg/Empty', 'ros2msg', b'')
        cid = w.register_channel('/bomb', 'cdr', sid, {'offered_qos_profiles': BOMB})
        w.add_metadata('rosbag2', {'serialized_metadata': BOMB})
        w.add_message(cid, 1, b'\x00\x01\x00\x00\x00', 1)
        w.finish()
    with BagReader(path) as bag:
        assert bag.topics['/bomb'].qos == ()
        assert bag.message_count == 1
        assert any('aliases' in w for w in bag.warnings)
        assert all(len(w) <= MESSAGE_MAX_CHARS for w in bag.warnings)


def test_one_line_caps_length_and_joins_lines() -> None:
    huge = 'x' * 30_000_000
    line = one_line(f'bad\nthing: {huge}')
    assert len(line) <= MESSAGE_MAX_CHARS and '\n' not in line and line.startswith('bad thing: xxx')
    assert line.endswith('(30000011 chars)')
    assert one_line('short\n message') == 'short message'


def test_metadata_yaml_of_our_writer_is_within_the_limits(corpus: Corpus) -> None:
    text = (corpus.clean / 'metadata.yaml').read_text()
    assert load_bag_yaml(text, 'm') == yaml.safe_load(text)

"""Item 7: a corrupt chunk (one flipped bit) is found, counted and skipped, never hidden:
info verifies CRCs, reindex salvages every readable chunk, readers count what they skip.
Expected counts come from the mcap library on the clean file and from rosbags."""
from __future__ import annotations

from pathlib import Path

import pytest
from support.corpus import Corpus, chunk_readable, chunks, rosbags_count

from robot_control.bag import BagReader, bag_info, format_info, reindex
from robot_control.results.analysis import load_run


def test_rosbags_refuses_the_flipped_bag(corpus: Corpus) -> None:
    """The corpus is what the issue describes: rosbags fails on the checksum."""
    with pytest.raises(Exception, match='(?i)checksum|crc'):
        rosbags_count(corpus.flipped)


def test_info_verifies_chunks_and_counts_only_the_readable(corpus: Corpus) -> None:
    readable = corpus.total - corpus.flipped_lost
    info = bag_info(corpus.flipped)
    assert info['chunks_verified'] and info['unreadable_chunks'] == 1
    assert info['message_count'] == readable and info['lost_messages'] == corpus.flipped_lost
    assert not info['lost_unknown']
    assert sum(t['count'] for t in info['topics']) == readable
    text = format_info(info)
    assert f'Messages:          {readable}\n' in text and 'unreadable' in text

    quick = bag_info(corpus.flipped, verify=False)  # trusts the summary, and says so
    assert not quick['chunks_verified'] and quick['message_count'] == corpus.total
    assert 'Chunk CRCs:        not verified' in format_info(quick)
    clean = format_info(bag_info(corpus.clean))
    assert 'Chunk CRCs:        verified' in clean and 'Warning' not in clean


def test_reading_skips_and_counts_the_bad_chunk(corpus: Corpus) -> None:
    with BagReader(corpus.flipped) as bag:
        got = sum(1 for _ in bag.messages())
        assert got == corpus.total - corpus.flipped_lost
        assert (bag.unreadable_chunks, bag.lost_messages) == (1, corpus.flipped_lost)
    run = load_run(corpus.flipped)
    assert run.skipped_messages == corpus.flipped_lost and run.unreadable_chunks == 1
    assert not run.skipped_at_least
    assert sum(run.counts.values()) == corpus.total - corpus.flipped_lost


def test_reindex_salvages_every_readable_chunk(corpus: Corpus) -> None:
    mcap = corpus.flipped / 'clean_0.mcap'
    damaged = mcap.read_bytes()
    out = reindex(corpus.flipped)
    assert out['rewritten'] == ['clean_0.mcap'] and out['originals'] == ['clean_0.mcap.orig']
    assert out['salvaged']['clean_0.mcap'] == {
        'unreadable_chunks': 1, 'kept': corpus.total - corpus.flipped_lost,
        'lost_messages': corpus.flipped_lost, 'lost_unknown': False}
    assert (corpus.flipped / 'clean_0.mcap.orig').read_bytes() == damaged  # the backup
    assert rosbags_count(corpus.flipped) == corpus.total - corpus.flipped_lost == \
        out['message_count']
    with BagReader(corpus.flipped) as repaired, BagReader(corpus.clean) as original:
        kept = [(m.topic, m.data, m.log_time_ns) for m in repaired.messages()]
        full = [(m.topic, m.data, m.log_time_ns) for m in original.messages()]
    # The same messages, bytes and times, less exactly the flipped chunk's.
    assert len(set(full) - set(kept)) == corpus.flipped_lost and set(kept) <= set(full)
    assert reindex(corpus.flipped)['rewritten'] == []  # now whole: left alone


def test_scan_skips_a_bad_chunk_of_a_truncated_file(corpus: Corpus) -> None:
    """No summary and a flipped bit: the walk skips that chunk (its length adds up) and
    keeps every later complete chunk, counting the lost ones from the message index."""
    layout = chunks(corpus.clean / 'clean_0.mcap')
    start, length, lost = layout[len(layout) // 2]
    mcap = corpus.truncated / 'clean_0.mcap'
    raw = bytearray(mcap.read_bytes())
    raw[start + length // 2] ^= 0x01
    assert not chunk_readable(bytes(raw), start)
    mcap.write_bytes(bytes(raw))
    expected = sum(n for _, _, n in layout[:-2]) - lost  # the file ends inside layout[-2]
    with BagReader(corpus.truncated, verify_chunks=True) as bag:
        assert bag.message_count == expected == sum(1 for _ in bag.messages())
        assert (bag.unreadable_chunks, bag.lost_messages, bag.lost_unknown) == (1, lost, False)
    out = reindex(corpus.truncated)
    assert out['message_count'] == expected == rosbags_count(corpus.truncated)


def test_reindex_of_a_plain_truncated_bag_is_unchanged(corpus: Corpus) -> None:
    layout = chunks(corpus.clean / 'clean_0.mcap')
    out = reindex(corpus.truncated)
    assert out['salvaged'] == {}
    assert out['message_count'] == sum(n for _, _, n in layout[:-2]) == \
        rosbags_count(corpus.truncated)


def test_flipped_bit_in_every_chunk_position(tmp_path: Path, corpus: Corpus) -> None:
    """Whichever chunk is hit, exactly its messages are lost, as the mcap library sees it
    (a flip that zstd decodes to the same bytes, and so the same CRC, loses nothing)."""
    layout = chunks(corpus.clean / 'clean_0.mcap')
    src = (corpus.clean / 'clean_0.mcap').read_bytes()
    hits = 0
    for i, (start, length, n) in enumerate(layout):
        path = tmp_path / f'hit{i}.mcap'
        raw = bytearray(src)
        raw[start + length - 20] ^= 0x04  # near the end of the compressed records
        path.write_bytes(bytes(raw))
        lost = 0 if chunk_readable(bytes(raw), start) else n
        hits += lost > 0
        with BagReader(path, verify_chunks=True) as bag:
            assert (bag.message_count, bag.lost_messages) == (corpus.total - lost, lost), i
            assert sum(1 for _ in bag.messages()) == corpus.total - lost
    assert hits >= len(layout) // 2  # most flips do corrupt a chunk

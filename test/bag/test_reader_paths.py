"""Item 5: every file of a bag resolves inside the bag directory, or the bag is refused
(UnsafeBagError) before any file is opened or rewritten."""
from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from support.corpus import Corpus, rosbags_count

from robot_control.bag import BagReader, UnsafeBagError, bag_info, reindex

HOSTILE = ('traversal_rel', 'traversal_abs', 'traversal_symlink')


@pytest.mark.parametrize('kind', HOSTILE)
def test_reader_refuses_files_outside_the_bag(corpus: Corpus, kind: str) -> None:
    bag = getattr(corpus, kind)
    with pytest.raises(UnsafeBagError, match='outside the bag directory|absolute path'):
        BagReader(bag)
    with pytest.raises(UnsafeBagError):
        bag_info(bag)


@pytest.mark.parametrize('kind', HOSTILE)
def test_reindex_never_touches_the_victim(corpus: Corpus, kind: str) -> None:
    bag = getattr(corpus, kind)
    before = sorted(p.name for p in corpus.victim.parent.iterdir())
    for target in (bag, *bag.glob('*.mcap')):
        with pytest.raises(UnsafeBagError):
            reindex(target)
    assert corpus.victim.read_bytes() == corpus.victim_bytes
    assert sorted(p.name for p in corpus.victim.parent.iterdir()) == before  # no .orig


def test_relative_paths_that_stay_inside_still_work(corpus: Corpus) -> None:
    """'sub/../x.mcap' and the old '<bag>/<file>' entries are inside: read as before."""
    for listed in ('sub/../clean_0.mcap', 'clean/clean_0.mcap'):
        bag = corpus.root / f'ok_{len(listed)}'
        shutil.copytree(corpus.clean, bag)
        (bag / 'sub').mkdir()
        meta = bag / 'metadata.yaml'
        meta.write_text(meta.read_text().replace('- clean_0.mcap', f'- {listed}'))
        with BagReader(bag) as reader:
            assert sum(1 for _ in reader.messages()) == corpus.total == rosbags_count(bag)


def test_symlinked_bag_directory_is_fine(corpus: Corpus, tmp_path: Path) -> None:
    """A link to a whole bag is the user's choice; only the bag's own files are checked."""
    link = tmp_path / 'link'
    link.symlink_to(corpus.clean)
    with BagReader(link) as reader:
        assert reader.message_count == corpus.total


def test_metadata_yaml_symlinked_outside_is_refused(corpus: Corpus, tmp_path: Path) -> None:
    """A metadata.yaml that is a link out of the bag is neither read nor replaced."""
    outside = tmp_path / 'secret.yaml'
    outside.write_text('not yours\n')
    bag = corpus.root / 'linked_meta'
    shutil.copytree(corpus.clean, bag)
    (bag / 'metadata.yaml').unlink()
    (bag / 'metadata.yaml').symlink_to(outside)
    for call in (BagReader, reindex):
        with pytest.raises(UnsafeBagError, match='metadata.yaml'):
            call(bag)
    assert outside.read_text() == 'not yours\n' and (bag / 'metadata.yaml').is_symlink()

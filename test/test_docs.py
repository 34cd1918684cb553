"""The README is a front door of at most 150 lines, its links resolve, and nothing refers outside
the repository."""
from __future__ import annotations

import re
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_the_readme_is_short_and_its_links_resolve() -> None:
    text = (REPO / 'README.md').read_text()
    assert len(text.splitlines()) <= 150
    links = re.findall(r'\]\(([^)#]+)(?:#[^)]*)?\)', text)
    assert links and [link for link in links if not (REPO / link).exists()] == []


def test_every_docs_page_link_resolves() -> None:
    missing = []
    for page in (REPO / 'docs').glob('*.md'):
        for link in re.findall(r'\]\(([^)#:]+)(?:#[^)]*)?\)', page.read_text()):
            if not (page.parent / link).exists():
                missing.append(f'{page.name}: {link}')
    assert missing == []


def test_no_tracked_file_refers_outside_the_repository() -> None:
    files = subprocess.run(['git', 'ls-files'], cwd=REPO, capture_output=True, text=True).stdout.split()
    outside = '../' + 'shared'   # the lecture's folder beside the project, which a clone lacks
    found = [f for f in files if (REPO / f).is_file() and outside in (REPO / f).read_text(errors='replace')]
    assert found == []

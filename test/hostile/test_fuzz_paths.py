"""Any path a user can type gets a return code and at most one line from the bag tools and
report, never a traceback (hypothesis, 1000+ cases, derandomized so CI is repeatable)."""
from __future__ import annotations

import contextlib
import io
import os
import tempfile

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robot_control.cli.main import main

# what argv can hold on POSIX: any character but NUL, non-UTF-8 bytes as lone surrogates
# (surrogateescape), path separators and dots among them
_CHARS = st.one_of(st.characters(blacklist_categories=('Cs',), blacklist_characters='\x00'),
                   st.sampled_from(['/', '.', '..', ' ', '\n', '*', '~', '-']),
                   st.integers(0x80, 0xFF).map(lambda b: chr(0xDC00 + b)))
PATHS = st.lists(_CHARS, min_size=1, max_size=40).map(''.join).filter(lambda p: not p.startswith('-'))
COMMANDS = st.sampled_from([('bag', 'info'), ('bag', 'reindex'), ('bag', 'play'), ('report',)])


@settings(max_examples=1200, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(command=COMMANDS, path=PATHS)
def test_any_path_gets_a_code_and_at_most_one_line(command: tuple[str, ...], path: str) -> None:
    here = os.getcwd()
    with tempfile.TemporaryDirectory() as scratch:
        os.chdir(scratch)   # relative paths land here, never in the repository
        out, err = io.StringIO(), io.StringIO()
        try:
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                extra = ['--out', os.path.join(scratch, 'out')] if command == ('report',) else []
                argv = [*command, path, *extra]
                try:
                    code = main(argv)
                except SystemExit as exc:   # argparse's own refusal of an argument
                    code = exc.code if isinstance(exc.code, int) else 2
        finally:
            os.chdir(here)
    lines = [ln for ln in err.getvalue().splitlines() if ln.strip()]
    assert isinstance(code, int) and code != 0, (command, path, code)
    assert 'Traceback' not in err.getvalue() + out.getvalue(), (command, path, err.getvalue()[-2000:])
    assert len(lines) <= 1, (command, path, lines)

"""robot_control.ros.logs: throttled warnings that say what they held back, capped lines."""
from __future__ import annotations

from robot_control.ros.logs import MAX_LINE, Throttle, capped


class _Logger:
    def __init__(self) -> None:
        self.lines: list[str] = []

    def warning(self, text: str) -> None:
        self.lines.append(text)


def test_one_line_per_period_per_key_and_the_next_says_how_many_were_held() -> None:
    now = [10_000_000_000]
    log = _Logger()
    t = Throttle(log, lambda: now[0], period=1.0)
    assert t.warning('a', 'first') and not t.warning('a', 'again') and not t.warning('a', 'again')
    assert t.warning('b', 'other key')
    now[0] += 1_000_000_000
    assert t.warning('a', 'later')
    assert log.lines == ['first', 'other key', 'later (+2 more like it)']


def test_a_clock_at_zero_or_jumping_back_lets_lines_through() -> None:
    now = [0]
    log = _Logger()
    t = Throttle(log, lambda: now[0], 1.0)
    assert t.warning('a', 'x') and t.warning('a', 'x')      # no /clock yet: nothing to throttle on
    now[0] = 5_000_000_000
    assert t.warning('a', 'x') and not t.warning('a', 'x')
    now[0] = 1_000_000_000                                  # sim time restarted
    assert t.warning('a', 'x')


def test_lines_are_capped() -> None:
    assert capped('short') == 'short'
    long = capped('x' * (MAX_LINE + 5000))
    assert len(long) < MAX_LINE + 100 and long.endswith('(5000 more characters)')
    log = _Logger()
    Throttle(log, lambda: 1, 1.0).warning('k', 'y' * 10**6)
    assert len(log.lines[0]) < MAX_LINE + 100

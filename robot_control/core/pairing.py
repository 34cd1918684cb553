"""Command pairing: every effort command answers exactly one published state.

The plant publishes state k (stamp s_k) and integrates step k -> k+1 with the command
computed for the newest state it has an answer for. A command says which state it answers
(its stamp; the ROS adapter carries it in the Float64MultiArray layout). What this module
decides, with no ROS in sight:

- a command for a state that was never published, or was answered already, is
  *unpaired*: counted and ignored (a stray publisher cannot shift the handshake);
- a command for an older state than the newest is *late*: usable, but its age in periods
  (newest index - its index) says how stale it is;
- at a tick, `select(max_age)` gives the newest answer no older than max_age periods,
  or None: the plant's safe action.
"""
from __future__ import annotations

from collections import OrderedDict
from typing import Any

import numpy as np

__all__ = ['CommandPairing', 'PAIRED', 'LATE', 'UNPAIRED', 'STAMP_LABEL_PREFIX', 'stamp_label', 'label_stamp',
           'feed_hold_stamps']

PAIRED, LATE, UNPAIRED = 'paired', 'late', 'unpaired'

#: How a command names its state: the label of its first layout dimension, `state_stamp_ns=<stamp>`.
STAMP_LABEL_PREFIX = 'state_stamp_ns='


def stamp_label(state_ns: int) -> str:
    return f'{STAMP_LABEL_PREFIX}{int(state_ns)}'


def label_stamp(label: str) -> int | None:
    """The state stamp a label names, or None when it names none."""
    if not label.startswith(STAMP_LABEL_PREFIX):
        return None
    text = label[len(STAMP_LABEL_PREFIX):]
    return int(text) if text.isdigit() and len(text) <= 20 else None


class CommandPairing:
    """Published state stamps (a bounded window) and the newest command that answers one."""

    def __init__(self, window: int = 200) -> None:
        if window < 1:
            raise ValueError(f'window: must be >= 1, got {window}')
        self.window = window
        self._index: OrderedDict[int, int] = OrderedDict()   # stamp ns -> step index
        self._answered: set[int] = set()
        self.newest: int | None = None                        # index of the newest published state
        self.best: tuple[int, np.ndarray] | None = None       # (index, command) of the newest answer

    def published(self, stamp_ns: int, index: int) -> None:
        """State `index` (strictly increasing) went out with stamp `stamp_ns`."""
        if self.newest is not None and index <= self.newest:
            raise ValueError(f'state index {index} is not after {self.newest}')
        self._index[stamp_ns] = index
        self.newest = index
        while len(self._index) > self.window:
            old, _ = self._index.popitem(last=False)
            self._answered.discard(old)

    def receive(self, stamp_ns: int | None, command: np.ndarray) -> str:
        """File a (validated) command; returns PAIRED, LATE or UNPAIRED."""
        index = None if stamp_ns is None else self._index.get(stamp_ns)
        if stamp_ns is None or index is None or stamp_ns in self._answered:
            return UNPAIRED
        self._answered.add(stamp_ns)
        if self.best is None or index > self.best[0]:
            self.best = (index, command)
        return PAIRED if index == self.newest else LATE

    def answered(self, stamp_ns: int) -> bool:
        return stamp_ns in self._answered

    def age(self) -> int | None:
        """Periods between the newest state and the newest answered one (None: no answer yet)."""
        if self.best is None or self.newest is None:
            return None
        return self.newest - self.best[0]

    def select(self, max_age: int) -> np.ndarray | None:
        """The command to apply now: the newest answer, if at most max_age periods old."""
        age = self.age()
        if age is None or age > max_age:
            return None
        assert self.best is not None
        return self.best[1]


def feed_hold_stamps(msg: Any) -> tuple[bool, int, int | None]:
    """(held, since_ns, until_ns) of a feed hold DiagnosticArray (an rclpy message or a bag's
    decoded one), or ValueError."""
    for st in msg.status:
        if st.name != 'feed_hold':
            continue
        kv = {v.key: v.value for v in st.values}
        try:
            held = {'true': True, 'false': False}[kv.get('held', '')]
            since = int(kv['since_ns'])
            until = int(kv['until_ns']) if kv.get('until_ns') else None
        except (KeyError, ValueError):
            raise ValueError('feed_hold status without held/since_ns/until_ns') from None
        if since < 0 or (until is not None and until < since):
            raise ValueError(f'feed_hold stamps out of order: since {since}, until {until}')
        return held, since, until
    raise ValueError('no feed_hold status in the message')

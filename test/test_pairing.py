"""robot_control.core.pairing: a command answers exactly one published state."""
from __future__ import annotations

import numpy as np
import pytest

from robot_control.core.pairing import LATE, PAIRED, UNPAIRED, CommandPairing


def tau(x: float) -> np.ndarray:
    return np.array([x, -x])


def test_a_command_for_the_newest_state_is_paired_and_applied() -> None:
    p = CommandPairing()
    p.published(100, 0)
    assert p.select(1) is None  # nothing yet: safe action
    assert p.receive(100, tau(1.0)) == PAIRED
    np.testing.assert_array_equal(p.select(0), tau(1.0))
    assert p.age() == 0


def test_unknown_missing_and_duplicate_stamps_are_unpaired_and_change_nothing() -> None:
    p = CommandPairing()
    p.published(100, 0)
    assert p.receive(None, tau(9.0)) == UNPAIRED      # a stray publisher without a stamp
    assert p.receive(12345, tau(9.0)) == UNPAIRED     # a state never published
    assert p.select(5) is None
    assert p.receive(100, tau(1.0)) == PAIRED
    assert p.receive(100, tau(9.0)) == UNPAIRED       # a second answer to the same state
    np.testing.assert_array_equal(p.select(0), tau(1.0))


def test_a_late_command_ages_with_every_state_and_expires_after_max_age() -> None:
    p = CommandPairing()
    p.published(100, 0)
    p.published(200, 1)
    assert p.receive(100, tau(1.0)) == LATE           # its state is no longer the newest
    assert p.age() == 1
    np.testing.assert_array_equal(p.select(1), tau(1.0))
    assert p.select(0) is None
    p.published(300, 2)
    assert p.select(1) is None                        # two periods old: the safe action
    assert p.receive(300, tau(3.0)) == PAIRED
    np.testing.assert_array_equal(p.select(0), tau(3.0))


def test_an_older_answer_never_replaces_a_newer_one() -> None:
    p = CommandPairing()
    for k in range(3):
        p.published(100 * (k + 1), k)
    assert p.receive(300, tau(3.0)) == PAIRED
    assert p.receive(100, tau(1.0)) == LATE
    np.testing.assert_array_equal(p.select(0), tau(3.0))


def test_missed_ticks_count_in_the_age() -> None:
    p = CommandPairing()
    p.published(100, 0)
    p.receive(100, tau(1.0))
    p.published(600, 5)                               # four ticks integrated but not published
    assert p.age() == 5 and p.select(4) is None


def test_the_window_forgets_old_states() -> None:
    p = CommandPairing(window=3)
    for k in range(5):
        p.published(k, k)
    assert p.receive(0, tau(1.0)) == UNPAIRED
    assert p.receive(4, tau(1.0)) == PAIRED


def test_state_indices_must_increase() -> None:
    p = CommandPairing()
    p.published(100, 3)
    with pytest.raises(ValueError):
        p.published(200, 3)
    with pytest.raises(ValueError):
        CommandPairing(window=0)


def test_stamp_label_round_trips_and_rejects_what_names_no_stamp() -> None:
    from robot_control.core.pairing import label_stamp, stamp_label
    assert stamp_label(1_797_394_931_000_000_005) == 'state_stamp_ns=1797394931000000005'
    assert label_stamp(stamp_label(12345)) == 12345
    for bad in ('', 'joints', 'state_stamp_ns=', 'state_stamp_ns=-5', 'state_stamp_ns=1e9',
                'state_stamp_ns=' + '9' * 21):
        assert label_stamp(bad) is None, bad


def test_feed_hold_stamps_read_any_message_shape() -> None:
    """The feed hold's key/values, from an rclpy message or a bag's decoded one (duck-typed)."""
    from types import SimpleNamespace as NS

    from robot_control.core.pairing import feed_hold_stamps

    def msg(**kv: str) -> NS:
        return NS(status=[NS(name='other', values=[]),
                          NS(name='feed_hold', values=[NS(key=k, value=v) for k, v in kv.items()])])
    assert feed_hold_stamps(msg(held='true', since_ns='5', until_ns='')) == (True, 5, None)
    assert feed_hold_stamps(msg(held='false', since_ns='5', until_ns='9')) == (False, 5, 9)
    for bad in (msg(held='maybe', since_ns='5'), msg(held='false', since_ns='9', until_ns='5'),
                NS(status=[])):
        with pytest.raises(ValueError):
            feed_hold_stamps(bad)

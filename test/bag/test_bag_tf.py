"""/tf in bags: which states get a TFMessage (TfThrottle, the recorder's tf_frequency)."""
from __future__ import annotations

import pytest

from robot_control.bag.tf import TfThrottle
from robot_control.params.schema import SCHEMA

MS = 1_000_000


def kept(frequency: float, stamps: list[int]) -> list[int]:
    throttle = TfThrottle(frequency)
    return [s for s in stamps if throttle.due(s)]


def test_a_grid_as_fine_as_the_interval_keeps_every_state() -> None:
    grid = [1_700_000_000_123_456_789 + k * 5 * MS for k in range(401)]   # 200 Hz, any t0
    assert kept(200.0, grid) == grid


def test_a_1khz_grid_at_200hz_keeps_every_fifth_state() -> None:
    grid = [k * MS for k in range(2001)]
    assert kept(200.0, grid) == grid[::5]


def test_zero_keeps_every_state_and_a_repeated_stamp_is_kept_once() -> None:
    grid = [k * MS for k in range(50)]
    assert kept(0.0, grid) == grid
    assert kept(200.0, [0, 0, 5 * MS, 5 * MS]) == [0, 5 * MS]


def test_the_default_keeps_one_per_state_at_the_lecture_rate() -> None:
    """A 200 Hz run's bag has a /tf for every state (test_stack_runs checks it end to end)."""
    assert SCHEMA['tf_frequency'].default == 200.0


def test_a_negative_or_nan_frequency_is_refused() -> None:
    for bad in (-1.0, float('nan')):
        with pytest.raises(ValueError, match='tf_frequency'):
            TfThrottle(bad)

"""robot_control.core.stats: bounded streaming summaries against numpy on seeded samples."""
from __future__ import annotations

import math

import numpy as np
import pytest

from robot_control.core.stats import StreamingStats

QS = (0.0, 1.0, 10.0, 50.0, 90.0, 99.0, 99.9, 100.0)


def _bound(x: np.ndarray, q: float, alpha: float) -> float:
    """The docstring's error bound for percentile q of sample x."""
    s = np.sort(x)
    r = q / 100.0 * (len(s) - 1)
    # plus min_value (1e-3 by default): a value closer to 0 than that counts as 0
    return alpha * max(abs(s[math.floor(r)]), abs(s[math.ceil(r)])) * (1 + 1e-9) + 1e-3


@pytest.mark.parametrize('name, sample', [
    ('lognormal compute times (us)', lambda rng: rng.lognormal(3.0, 1.0, 100_000)),
    ('uniform step times (us)', lambda rng: rng.uniform(50.0, 400.0, 100_000)),
    ('heavy tail', lambda rng: rng.pareto(1.5, 50_000) * 100.0 + 1.0),
    ('latencies with both signs', lambda rng: rng.normal(100.0, 400.0, 100_000)),
    ('few samples', lambda rng: rng.lognormal(2.0, 0.5, 7)),
])
def test_percentiles_within_the_stated_error_of_numpy(name: str, sample) -> None:
    x = sample(np.random.default_rng(20261216))
    for alpha in (0.005, 0.02):
        s = StreamingStats(alpha=alpha)
        s.extend(x)
        got = s.percentiles(QS)
        want = np.percentile(x, QS)
        for q, g, w in zip(QS, got, want, strict=True):
            assert abs(g - w) <= _bound(x, q, alpha), (name, alpha, q, g, w)


def test_count_mean_min_max_are_exact() -> None:
    x = np.random.default_rng(7).lognormal(3.0, 1.0, 200_001)
    s = StreamingStats()
    for v in x:
        s.add(float(v))
    assert s.count == len(s) == len(x)
    assert s.max == x.max() and s.min == x.min()
    assert s.mean == pytest.approx(x.mean(), rel=1e-12)
    summary = s.summary()
    assert summary['n'] == len(x) and summary['max'] == x.max()
    assert set(summary) >= {'p50', 'p99', 'max', 'n'}  # the keys the node stats files have always had


def test_memory_does_not_grow_with_the_number_of_samples() -> None:
    s = StreamingStats()
    before = s.nbytes
    assert before < 64 * 1024
    rng = np.random.default_rng(3)
    for _ in range(5):
        s.extend(rng.lognormal(3.0, 2.0, 20_000))
    assert s.nbytes == before
    assert s._pos.shape == s._neg.shape  # noqa: SLF001 - the fixed arrays themselves


def test_tiny_zero_and_out_of_range_values() -> None:
    s = StreamingStats(alpha=0.01, min_value=1e-3, max_value=1e3)
    s.extend([0.0, 1e-6, -1e-6])
    assert s.percentile(50) == 0.0
    s = StreamingStats(alpha=0.01, min_value=1e-3, max_value=1e3)
    s.extend([1e6] * 3)
    assert s.percentile(50) == 1e6   # clamped to the exact min/max, though beyond the last bucket
    s.add(float('nan'))              # no rank: ignored
    assert s.count == 3


def test_empty_and_bad_arguments() -> None:
    s = StreamingStats()
    assert s.summary() == {} and math.isnan(s.mean) and math.isnan(s.percentile(50))
    with pytest.raises(ValueError):
        StreamingStats(alpha=0.0)
    with pytest.raises(ValueError):
        StreamingStats(min_value=10.0, max_value=1.0)
    s.add(1.0)
    with pytest.raises(ValueError):
        s.percentile(101)


def test_node_percentiles_helper_keeps_its_keys() -> None:
    """spin.percentiles, what every node's stats file is written with: same keys for a list or a summary."""
    pytest.importorskip('rclpy')
    from robot_control.ros.spin import percentiles
    x = list(np.random.default_rng(1).uniform(10.0, 20.0, 1000))
    s = StreamingStats()
    s.extend(x)
    exact, streamed = percentiles(x), percentiles(s)
    assert set(exact) <= set(streamed) and {'p50', 'p99', 'max', 'n'} <= set(exact)
    assert streamed['n'] == exact['n'] and streamed['max'] == exact['max']
    for k in ('p50', 'p99'):
        assert streamed[k] == pytest.approx(exact[k], rel=0.006)
    assert percentiles(StreamingStats()) == {} == percentiles([])


def test_an_add_interrupted_mid_way_leaves_readable_percentiles() -> None:
    """A SIGINT lands between bytecodes: KeyboardInterrupt inside add(), then the node's
    close() reads the percentiles (seen under CI load: IndexError, the plant exited 1)."""
    class Interrupted(StreamingStats):
        boom = False

        def _bucket(self, a: float) -> int:
            if self.boom:
                raise KeyboardInterrupt
            return super()._bucket(a)
    s = Interrupted()
    s.extend([1.0, 2.0, 3.0])
    s.boom = True
    with pytest.raises(KeyboardInterrupt):
        s.add(4.0)
    p50, p99 = s.percentiles([50.0, 99.0])
    assert s.count == 3 and abs(p50 - 2.0) < 0.05 and abs(p99 - 3.0) < 0.1


def test_reset_starts_a_window_again() -> None:
    s = StreamingStats()
    s.extend([1e5] * 50)
    s.reset()
    assert s.count == 0 and math.isnan(s.percentile(99))
    s.extend([2.0, 3.0])
    assert s.count == 2 and s.max == 3.0 and abs(s.percentile(99) - 3.0) < 0.05

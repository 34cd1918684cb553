"""Bounded streaming statistics for per-step samples (compute times, step times, latencies).

A node that runs for days cannot keep every sample: at 200 Hz a list of floats grows by
about 23 MB an hour. :class:`StreamingStats` keeps, in a fixed-size structure (44 KB with
the defaults, whatever the number of samples),

* exactly: the count, the mean (a running sum), the minimum and the maximum;
* approximately: any percentile, from a log-spaced histogram (the DDSketch layout), within a
  relative ``alpha`` of numpy's; the class docstring gives the exact bound.

No rclpy here: the nodes use it through ``robot_control.ros.spin.percentiles``. See
docs/health.md (the nodes' stats).
"""
from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np
import numpy.typing

__all__ = ['StreamingStats', 'percentile_summary']


class StreamingStats:
    """Count, mean, min, max (exact) and percentiles (relative error <= alpha) in O(1) memory.

    Bucket ``i`` of the positive histogram holds the values in ``(gamma**(i-1), gamma**i]`` with
    ``gamma = (1 + alpha) / (1 - alpha)``, and stands for ``2 gamma**i / (gamma + 1)``, which is
    within a relative ``alpha`` of every value in the bucket (negative values are mirrored into
    their own histogram). A percentile is taken as numpy's default (``method='linear'``) takes
    it: rank ``r = q / 100 * (n - 1)``, then linear interpolation between the order statistics
    ``floor(r)`` and ``ceil(r)``, here between their buckets' values. So, for
    ``min_value <= |x| <= max_value``::

        |percentile(q) - numpy.percentile(x, q)| <= alpha * max(|x_(floor r)|, |x_(ceil r)|)

    (plus float rounding at a bucket edge), and the result is clamped to the exact
    ``[min, max]``. Values with ``|x| < min_value`` are counted as 0 (absolute error below
    ``min_value``); values beyond ``max_value`` fall in the last bucket (relative error up to
    their ratio to ``max_value``; ``max`` stays exact). The defaults (``alpha`` 0.5 %,
    ``min_value`` 1e-3, ``max_value`` 1e9: 1 ns to 1000 s in microseconds) need 2 x 2,764
    int64 buckets, 44 KB per summary.
    """

    __slots__ = ('alpha', 'min_value', 'max_value', '_gamma', '_inv_log_gamma', '_offset', '_size',
                 '_pos', '_neg', '_zero', 'count', '_sum', 'min', 'max')

    def __init__(self, alpha: float = 0.005, min_value: float = 1e-3, max_value: float = 1e9) -> None:
        if not 0.0 < alpha < 1.0:
            raise ValueError(f'alpha: must be in (0, 1), got {alpha}')
        if not (0.0 < min_value < max_value and math.isfinite(max_value)):
            raise ValueError(f'min_value and max_value: need 0 < min_value < max_value < inf, '
                             f'got {min_value}, {max_value}')
        self.alpha = float(alpha)
        self.min_value = float(min_value)
        self.max_value = float(max_value)
        self._gamma = (1.0 + alpha) / (1.0 - alpha)
        self._inv_log_gamma = 1.0 / math.log(self._gamma)
        # bucket of |x| is ceil(log_gamma |x|) - offset, 0 .. size - 1
        self._offset = math.ceil(math.log(min_value) * self._inv_log_gamma)
        self._size = math.ceil(math.log(max_value) * self._inv_log_gamma) - self._offset + 1
        self._pos = np.zeros(self._size, dtype=np.int64)
        self._neg = np.zeros(self._size, dtype=np.int64)
        self._zero = 0
        self.count = 0
        self._sum = 0.0
        self.min = math.inf
        self.max = -math.inf

    def reset(self) -> None:
        """Forget every sample (the histogram keeps its size): a window starts again."""
        self._pos[:] = 0
        self._neg[:] = 0
        self._zero = 0
        self.count = 0
        self._sum = 0.0
        self.min = math.inf
        self.max = -math.inf

    # -- adding ------------------------------------------------------------------------
    def _bucket(self, a: float) -> int:
        i = math.ceil(math.log(a) * self._inv_log_gamma) - self._offset
        return 0 if i < 0 else (self._size - 1 if i >= self._size else i)

    def add(self, x: float) -> None:
        """One sample (NaN is ignored: it has no rank). About 1 us: fit for a control loop."""
        if x != x:
            return
        if x >= self.min_value:
            self._pos[self._bucket(x)] += 1
        elif x <= -self.min_value:
            self._neg[self._bucket(-x)] += 1
        else:
            self._zero += 1
        # the count after the bucket: a SIGINT between the two (KeyboardInterrupt, then the
        # node's close() reads the percentiles) once left the count one above the histogram
        self.count += 1
        self._sum += x
        if x < self.min:
            self.min = x
        if x > self.max:
            self.max = x

    def extend(self, xs: Iterable[float]) -> None:
        for x in xs:
            self.add(float(x))

    # -- reading -----------------------------------------------------------------------
    def __len__(self) -> int:
        return self.count

    @property
    def mean(self) -> float:
        return self._sum / self.count if self.count else math.nan

    def _order_statistic(self, k: int, cum: np.ndarray, values: np.ndarray) -> float:
        """The bucket value of the k-th smallest sample (0-based)."""
        return float(values[int(np.searchsorted(cum, k, side='right'))])

    def percentiles(self, qs: Iterable[float]) -> list[float]:
        """Percentiles (0..100) as numpy.percentile's default method, within the stated error."""
        qs = list(qs)
        if not self.count:
            return [math.nan for _ in qs]
        # ascending: negative buckets from the largest magnitude, zero, positive buckets
        counts = np.concatenate([self._neg[::-1], [self._zero], self._pos])
        idx = np.arange(self._size)
        pos_values = 2.0 * self._gamma ** (idx + self._offset) / (self._gamma + 1.0)
        values = np.concatenate([-pos_values[::-1], [0.0], pos_values])
        cum = np.cumsum(counts)
        n = int(cum[-1])   # the histogram's own total: what the ranks index
        out = []
        for q in qs:
            if not 0.0 <= q <= 100.0:
                raise ValueError(f'percentile must be in [0, 100], got {q}')
            r = q / 100.0 * (n - 1)
            lo, hi = math.floor(r), math.ceil(r)
            v_lo = self._order_statistic(lo, cum, values)
            v = v_lo if hi == lo else v_lo + (r - lo) * (self._order_statistic(hi, cum, values) - v_lo)
            out.append(min(max(v, self.min), self.max))
        return out

    def percentile(self, q: float) -> float:
        return self.percentiles([q])[0]

    def summary(self) -> dict[str, float]:
        """p50, p99, max, n and mean, as the nodes' stats files hold them ({} with no sample)."""
        if not self.count:
            return {}
        p50, p99 = self.percentiles([50.0, 99.0])
        return {'p50': p50, 'p99': p99, 'max': float(self.max), 'n': self.count, 'mean': self.mean}

    @property
    def nbytes(self) -> int:
        """Bytes held by the histogram (fixed at construction)."""
        return int(self._pos.nbytes + self._neg.nbytes)


def percentile_summary(a: np.typing.ArrayLike) -> dict[str, float]:
    """p50, p99 and max of a sample."""
    x = np.asarray(a, dtype=float)
    return {'p50': float(np.percentile(x, 50)), 'p99': float(np.percentile(x, 99)), 'max': float(np.max(x))}

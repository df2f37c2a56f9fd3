"""The statistics a campaign report prints: a mean with its 95 % interval, a success rate with Wilson's.

Both are the textbook intervals a reader can check by hand:

- the mean of n values with the Student-t interval ``mean +- t(0.975, n - 1) s / sqrt(n)`` (s the
  sample standard deviation), which assumes roughly normal errors and is exact for them;
- a success rate k/n with the Wilson score interval, which stays inside [0, 1] and keeps its coverage
  at rates near 0 or 1 and for small n, where the normal approximation does not (a 50 of 50 campaign
  gives [0.929, 1], not [1, 1]).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from scipy import stats

#: Two-sided confidence of every interval the report prints.
CONFIDENCE = 0.95


@dataclass(frozen=True, slots=True)
class Interval:
    estimate: float
    low: float
    high: float

    def as_list(self) -> list[float]:
        return [self.low, self.high]


def mean_interval(values: Sequence[float], confidence: float = CONFIDENCE) -> Interval:
    """Mean and Student-t interval of the finite values (NaN are left out: a metric a case could not
    measure). One value: the interval is that value's (no spread to estimate). None: all NaN."""
    xs = [float(v) for v in values if math.isfinite(float(v))]
    if not xs:
        return Interval(math.nan, math.nan, math.nan)
    n = len(xs)
    mean = math.fsum(xs) / n
    if n == 1:
        return Interval(mean, mean, mean)
    sd = math.sqrt(math.fsum((x - mean) ** 2 for x in xs) / (n - 1))
    half = float(stats.t.ppf(0.5 + confidence / 2, n - 1)) * sd / math.sqrt(n)
    return Interval(mean, mean - half, mean + half)


def wilson_interval(successes: int, n: int, confidence: float = CONFIDENCE) -> Interval:
    """Success rate k/n and its Wilson score interval (NaN for n = 0)."""
    if n <= 0:
        return Interval(math.nan, math.nan, math.nan)
    if not 0 <= successes <= n:
        raise ValueError(f"successes must be in [0, {n}], got {successes}")
    z = float(stats.norm.ppf(0.5 + confidence / 2))
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return Interval(p, max(0.0, centre - half), min(1.0, centre + half))

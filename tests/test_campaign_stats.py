"""The report's intervals against independent computations (statsmodels' formulas, by hand)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from atdm_sitl.campaign.stats import mean_interval, wilson_interval


def test_wilson_matches_the_closed_form_and_known_values():
    # 50 of 50: the classic "rule of three"-like bound, Wilson gives 0.9287 (n = 50, z = 1.96).
    iv = wilson_interval(50, 50)
    assert iv.estimate == 1.0 and iv.high == 1.0
    assert iv.low == pytest.approx(0.92865, abs=1e-4)
    # 49 of 50 against the formula written out independently.
    z, n, p = stats.norm.ppf(0.975), 50, 49 / 50
    lo = (p + z**2 / (2 * n) - z * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2))) / (1 + z**2 / n)
    assert wilson_interval(49, 50).low == pytest.approx(lo, rel=1e-12)
    assert wilson_interval(0, 10).low == 0.0 and wilson_interval(0, 10).high == pytest.approx(0.27753, abs=1e-4)
    assert math.isnan(wilson_interval(0, 0).estimate)
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def test_mean_interval_is_scipys_t_interval_and_skips_nan():
    rng = np.random.default_rng(7)
    xs = rng.normal(0.3, 0.05, 20)
    lo, hi = stats.t.interval(0.95, len(xs) - 1, loc=xs.mean(), scale=stats.sem(xs))
    iv = mean_interval([*xs, math.nan])
    assert iv.estimate == pytest.approx(xs.mean(), rel=1e-12)
    assert (iv.low, iv.high) == (pytest.approx(lo, rel=1e-9), pytest.approx(hi, rel=1e-9))
    one = mean_interval([2.5])
    assert (one.low, one.estimate, one.high) == (2.5, 2.5, 2.5)
    assert math.isnan(mean_interval([math.nan]).estimate)

"""Eq. (time_ratio) and Eq. (bit_ratio) on hand-worked numbers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from sim.metrics import bit_ratios, bits_reference, cost_ratios, mean_ci95


def test_cost_ratio_by_hand() -> None:
    # C_max = 200; costs 60, 100, 140 -> ratios 0.3, 0.5, 0.7, r_cost = 0.5
    r = cost_ratios([60, 100, 140], 200.0)
    assert r.tolist() == pytest.approx([0.3, 0.5, 0.7])
    mean, half = mean_ci95(r)
    # s = 0.2, t_{0.975, 2} = 4.302652..., half = 4.3027 * 0.2 / sqrt(3)
    assert mean == pytest.approx(0.5)
    assert half == pytest.approx(4.302652729911275 * 0.2 / np.sqrt(3))
    with pytest.raises(ValueError):
        cost_ratios([1.0], 0.0)


def test_bit_ratio_uses_the_method_with_most_total_bits() -> None:
    bits = {"a": [100, 300], "b": [200, 100], "c": [50, 50]}
    # totals 400, 300, 100 -> B_max is method a, episode by episode
    assert bits_reference(bits) == "a"
    r = bit_ratios(bits)
    assert r["a"].tolist() == [1.0, 1.0]
    assert r["b"].tolist() == pytest.approx([2.0, 1 / 3])
    assert r["c"].tolist() == pytest.approx([0.5, 1 / 6])


def test_ci_matches_scipy_interval() -> None:
    x = np.random.default_rng(4).normal(size=40)
    mean, half = mean_ci95(x)
    lo, hi = stats.t.interval(0.95, len(x) - 1, loc=x.mean(), scale=stats.sem(x))
    assert (mean - half, mean + half) == pytest.approx((lo, hi))
    assert mean_ci95([2.0]) == (2.0, 0.0)

"""The paper's metrics, Eq. (time_ratio) and Eq. (bit_ratio), with 95% confidence intervals.

r_cost = (1/n) sum_i C(i) / C_max, C_max the Uninformed cost of episode i
(the Uninformed Actor's episode does not depend on the Sensors, so it is one
number per map, start and goal).

r_bits = (1/n) sum_i B(i) / B_max(i), where B(i) is the total body bits all
Sensors sent in episode i (from the codec) and B_max(i) is B(i) of the method
whose sum over all episodes is largest in that scenario.

Confidence intervals: mean +- t_{0.975, n-1} * s / sqrt(n) (half-width reported).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from scipy import stats


def mean_ci95(values: Sequence[float]) -> tuple[float, float]:
    """Mean and half-width of its 95% confidence interval (Student t); 0 for n < 2."""
    x = np.asarray(values, dtype=float)
    if x.size == 0:
        return float("nan"), float("nan")
    if x.size < 2:
        return float(x.mean()), 0.0
    half = stats.t.ppf(0.975, x.size - 1) * x.std(ddof=1) / np.sqrt(x.size)
    return float(x.mean()), float(half)


def cost_ratios(costs: Sequence[float], c_max: float | Sequence[float]) -> np.ndarray:
    """C(i) / C_max per episode, Eq. (time_ratio) before averaging. ``c_max`` is one number,
    or one per episode (``--pairs random``: every episode has its own C_max(i))."""
    c = np.asarray(c_max, dtype=float)
    if not np.all(c > 0):
        raise ValueError(f"C_max must be positive, got {c_max}")
    return np.asarray(costs, dtype=float) / c


def bits_reference(bits: Mapping[str, Sequence[float]]) -> str:
    """The method with the largest total bits over all episodes (defines B_max).

    A tie on the total goes to the method whose name sorts last, so the choice never
    depends on the order of ``bits``.
    """
    return max(bits, key=lambda m: (float(np.sum(bits[m])), m))


def bit_ratios(bits: Mapping[str, Sequence[float]]) -> dict[str, np.ndarray]:
    """B(i) / B_max(i) per method and episode, Eq. (bit_ratio) before averaging (bits / bits).

    Where the B_max method sent nothing in episode i, a method that sent nothing too has
    ratio 0, and one that sent bits has NaN: its ratio to nothing is undefined, and NaN
    carries into r_bits instead of a made-up number. (The simulator cannot produce this;
    every Sensor sends T + 1 payloads.)
    """
    ref = np.asarray(bits[bits_reference(bits)], dtype=float)
    out = {}
    for name, b in bits.items():
        b = np.asarray(b, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = b / np.where(ref > 0, ref, 1.0)
        out[name] = np.where(ref > 0, ratio, np.where(b > 0, np.nan, 0.0))
    return out

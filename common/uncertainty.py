"""Compression uncertainty: the per-cell bound h of Proposition 1, Eq. (bounds).

Every compressed cell ``i`` containing cell ``j`` gives ``|x_j - o_i| <= nu_i =
sqrt(N_i V_i)`` (Eq. (variance_ineq)), hence the interval Eq. (x_bounds) of the true map and
of every valid estimate (:func:`uncertainty_interval`); ``h_j``, Eq. (bounds_b), is its
width (:func:`uncertainty_bound`). The interval is widened for quantised payloads and cut
by each group's mean and the box (:func:`member_bounds`), so it always contains the true
map. Map values and ``h`` in [0, 1]; the encoder and the action selector rely on these
conventions.
"""

from __future__ import annotations

import numpy as np

from common.constraints import Abstraction, ConstraintSet


def member_bounds(ab: Abstraction) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(cells, lower, upper)``: the bound every member of ``ab`` gets from its compressed
    cell ``i``.

    Mean/box bound: through its mean and ``0 <= x <= 1``, ``x_j <= N_i m_i`` and
    ``x_j >= 1 - N_i (1 - m_i)``, ``m_i`` the true mean; the whole bound when the variance
    is not transmitted. With the variance it is intersected with Eq. (x_bounds) (both are
    valid, so the intersection is too, and never wider than the paper's interval).
    Quantised payloads (``mean_tol``, ``var_tol`` > 0, half quantisation steps): ``m_i`` lies
    within ``mean_tol`` of ``o_i`` and the true spread is at most ``V_i + var_tol``, so
    ``o_i - mean_tol - nu_i <= x_j <= o_i + mean_tol + nu_i`` with ``nu_i = sqrt(N_i (V_i +
    var_tol))``, and the mean/box bound uses ``o_i +- mean_tol``.
    """
    g = ab.group
    size = ab.sizes[g].astype(np.float64)
    hi_mean = ab.mean[g] + ab.mean_tol
    lo_mean = ab.mean[g] - ab.mean_tol
    upper = size * hi_mean
    lower = 1.0 - size * (1.0 - lo_mean)
    if ab.variance is not None:
        nu = np.sqrt(size * np.maximum(ab.variance[g] + ab.var_tol, 0.0))
        upper = np.minimum(upper, hi_mean + nu)
        lower = np.maximum(lower, lo_mean - nu)
    return ab.cells, lower, upper


def free_share_bound(ab: Abstraction, eps: float) -> tuple[np.ndarray, np.ndarray]:
    """``(cells, q)``: for every member ``j`` of ``ab``, a bound ``q`` on the share of its
    compressed cell ``i``'s ``N_i`` cells that are traversable (``x <= eps``, Eq.
    (cell_cost)); the ``plan_on = "majority"`` evidence (actor.plan_values).

    Cantelli's one-sided inequality on the empirical distribution of the ``N_i`` values
    (mean ``m_i``, variance ``V_i`` of Eq. (variance)): for ``k = m_i - eps > 0`` the share
    of values ``<= m_i - k`` is at most ``V_i / (V_i + k^2)``; for ``m_i <= eps`` nothing is
    bounded (``q = 1``). The bound is increasing in ``V_i`` and decreasing in ``k``, so the
    largest variance and the smallest mean the payload allows are used: ``m_i >= o_i -
    mean_tol`` and ``V_i <= V_i + var_tol`` (quantised payloads, as in
    :func:`member_bounds`), and ``V_i <= m (1 - m)`` for values in [0, 1] (the whole bound
    when the variance is not transmitted; ``m`` over ``o_i +- mean_tol``; 0 for a
    compressed cell of one cell, whose value is its mean). Unlike Eq.
    (x_bounds), which must hold for one cell carrying all the spread, this bounds how many
    cells can be free: a window of values 0.6-1.0 proves no cell a wall (``nu = sqrt(49
    V)`` is 0.8) but at most 13 % of it free. Units: shares in [0, 1].
    """
    g = ab.group
    lo = ab.mean - ab.mean_tol
    hi = ab.mean + ab.mean_tol
    m = np.clip(np.where(hi < 0.5, hi, np.where(lo > 0.5, lo, 0.5)), 0.0, 1.0)
    spread = m * (1.0 - m)  # the largest variance of values in [0, 1] with such a mean
    spread = np.where(ab.sizes == 1, 0.0, spread)  # one cell: its value is the mean
    if ab.variance is not None:
        spread = np.minimum(spread, np.maximum(ab.variance + ab.var_tol, 0.0))
    k = lo - eps
    with np.errstate(divide="ignore", invalid="ignore"):
        q = np.where(k > 0, spread / (spread + k * k), 1.0)
    return ab.cells, q[g]


def tighten(lower: np.ndarray, upper: np.ndarray, ab: Abstraction) -> None:
    """Intersect the interval ``[lower, upper]`` (in place, shape (N,)) with ``ab``'s bounds."""
    cells, lo, hi = member_bounds(ab)
    np.maximum.at(lower, cells, lo)
    np.minimum.at(upper, cells, hi)


def uncertainty_interval(cs: ConstraintSet) -> tuple[np.ndarray, np.ndarray]:
    """``(lower, upper)``, each (N,): every map in ``cs`` (the true one included) lies in it.

    Eq. (x_bounds) over all abstractions of ``cs``, intersected with [0, 1] and with the
    exact observations (a point interval where ``cs.exact`` is not NaN).
    """
    lower = np.zeros(cs.n_cells)
    upper = np.ones(cs.n_cells)
    if cs.abstractions:
        parts = [member_bounds(ab) for ab in cs.abstractions]
        cells = np.concatenate([p[0] for p in parts])
        np.maximum.at(lower, cells, np.concatenate([p[1] for p in parts]))
        np.minimum.at(upper, cells, np.concatenate([p[2] for p in parts]))
    return observe(lower, upper, cs.exact)


def observe(
    lower: np.ndarray, upper: np.ndarray, exact: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The interval with exactly observed cells (not NaN in ``exact``) set to their value."""
    seen = ~np.isnan(exact)
    lower, upper = lower.copy(), upper.copy()
    lower[seen] = upper[seen] = np.clip(exact[seen], 0.0, 1.0)
    return lower, upper


def bound_from_interval(lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """``h = clip(min(upper, 1) - max(lower, 0), 0, 1)``, the width of the interval (units of a
    map value, in [0, 1]).

    With :func:`uncertainty_interval`'s bounds this is Eq. (bounds_b) tightened by each
    group's mean and the [0, 1] box (docs/design.md, "Uncertainty bound h"): never wider
    than the paper's h, and still a bound on the range of x_j over C_t (Proposition 1).
    """
    return np.clip(np.minimum(upper, 1.0) - np.maximum(lower, 0.0), 0.0, 1.0)


def uncertainty_bound(cs: ConstraintSet) -> np.ndarray:
    """Eq. (bounds): the per-cell upper bound ``h_j`` (N,) of the compression uncertainty.

    No information (a cell in no compressed cell, not observed) gives 1, an exactly
    observed cell 0; the interval is intersected with [0, 1] before the width is taken,
    ``h`` is clipped to [0, 1], and contradicting data (an empty interval) give 0.
    """
    return bound_from_interval(*uncertainty_interval(cs))

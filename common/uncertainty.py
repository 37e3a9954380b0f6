"""Compression uncertainty: the per-cell bound h of Proposition 1, Eq. (bounds).

For a cell ``j`` and every compressed cell ``i`` containing it (all abstractions
received so far), Eq. (variance) gives ``|x_j - o_i| <= nu_i = sqrt(N_i V_i)``
(Eq. (variance_ineq)), so ``max_i (o_i - nu_i) <= x_j <= min_i (o_i + nu_i)``
(Eq. (x_bounds)) for the true map and for every valid estimate, and
``h_j = min_i (nu_i + o_i) + min_i (nu_i - o_i)`` (Eq. (bounds_b)) is the width of
that interval. Units: map values in [0, 1], ``h_j`` in the same units.

Conventions (implemented here, relied on by the encoder and the action selector):

* No information (a cell in no compressed cell, not observed): ``h_j = 1``
  (interval [0, 1]). An exactly observed cell: ``h_j = 0``.
* The interval is intersected with [0, 1] (from both sides) before the width is
  taken, and ``h`` is clipped to [0, 1]; contradicting data (an empty interval) give 0.
* Every compressed cell also bounds its members through its mean and the box
  ``0 <= x <= 1``: ``x_j <= N_i m_i`` and ``x_j >= 1 - N_i (1 - m_i)`` with ``m_i`` the
  true mean. This is the whole bound when the variance is not transmitted, and it
  is intersected with the variance bound when it is (both are valid, so the
  intersection is too; it is never wider than the paper's interval).
* Quantised payloads (``mean_tol``, ``var_tol`` > 0, half quantisation steps): the true
  mean ``m_i`` lies within ``mean_tol`` of ``o_i`` and the true spread about it is
  ``V_i^true <= V_i + var_tol``, so ``|x_j - m_i| <= sqrt(N_i (V_i + var_tol))`` and
  ``o_i - mean_tol - nu_i <= x_j <= o_i + mean_tol + nu_i`` with
  ``nu_i = sqrt(N_i (V_i + var_tol))``; the mean/box bound uses ``o_i +- mean_tol``.
  The interval therefore always contains the true map.
"""

from __future__ import annotations

import numpy as np

from common.constraints import Abstraction, ConstraintSet


def member_bounds(ab: Abstraction) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(cells, lower, upper)``: the bound every member of ``ab`` gets from its compressed
    cell (the variance bound of Eq. (x_bounds) widened as above, and the mean/box bound)."""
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
    """Eq. (bounds): the per-cell upper bound ``h_j`` (N,) of the compression uncertainty."""
    return bound_from_interval(*uncertainty_interval(cs))

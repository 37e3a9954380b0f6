"""Slow, test-only reference for the decoder and seeded case generators.

``reference_decode`` writes Eq. (decod_paper) over the intersection of the
Eq. (constraints_abstraction) sets directly, one cvxpy constraint per
compressed cell over all N map cells, and solves it with Clarabel. It shares
no code with :mod:`common.decoder` (no deductions, no components, no fast
path), so agreement between the two is an independent check.

The generators build decoder inputs without the codebook: random smooth maps
with saturated (flat) regions at 0 and 1, random partitions of 7 x 7 windows
(some cells left out), Sensors on seeded random walks.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import cvxpy as cp
import numpy as np
from scipy import ndimage

from common.constraints import Abstraction, ConstraintSet
from common.grid import window_fits, window_indices

WINDOW = (7, 7)
# Tight Clarabel tolerances: the problems have no strictly feasible point (the true map
# lies on every variance bound), so the defaults leave errors of ~1e-6 in x.
TIGHT = {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-12, "tol_ktratio": 1e-10,
         "max_iter": 500}


def reference_constraints(cs: ConstraintSet, x: cp.Variable) -> list:
    """The intersection of the Eq. (constraints_abstraction) sets of ``cs`` on ``x``, in cvxpy.

    Exact abstractions (tolerances 0): mean equality and (1/N_i) sum (x_j - o_i)^2 <= V_i.
    Quantised: |mean_i(x) - o_i| <= mean_tol and (1/N_i) sum (x_j - mean_i(x))^2 <= V_i + var_tol.
    """
    cons = [x >= 0, x <= 1]
    seen = ~np.isnan(cs.exact)
    if seen.any():
        cons.append(x[np.flatnonzero(seen)] == cs.exact[seen])
    for ab in cs.abstractions:
        for i in range(ab.k):
            members = ab.members(i)
            xi = x[members]
            size = members.size
            mean = cp.sum(xi) / size
            o = float(ab.mean[i])
            if ab.mean_tol == 0.0:
                cons.append(mean == o)
            else:
                cons.append(cp.abs(mean - o) <= ab.mean_tol)
            if ab.variance is None:
                continue
            v = float(ab.variance[i])
            if ab.mean_tol == 0.0 and ab.var_tol == 0.0:
                cons.append(cp.sum_squares(xi - o) <= size * v)
            else:
                cons.append(cp.sum_squares(xi - mean) <= size * (v + ab.var_tol))
    return cons


def _solve(prob: cp.Problem) -> None:
    with warnings.catch_warnings():  # "Solution may be inaccurate": reported as the status
        warnings.simplefilter("ignore", UserWarning)
        prob.solve(solver=cp.CLARABEL, **TIGHT)


def reference_decode(cs: ConstraintSet) -> tuple[np.ndarray, str]:
    """Solve Eq. (decod_paper) directly over :func:`reference_constraints`; (xhat, cvxpy status)."""
    x = cp.Variable(cs.n_cells)
    prob = cp.Problem(cp.Minimize(cp.sum_squares(x - 0.5)), reference_constraints(cs, x))
    _solve(prob)
    if x.value is None:
        return np.full(cs.n_cells, np.nan), str(prob.status)
    return np.asarray(x.value, dtype=np.float64), str(prob.status)


def reference_ranges(cs: ConstraintSet, cells: np.ndarray) -> np.ndarray:
    """H_j = max x_j - min x_j over the set of ``cs`` for each j in ``cells`` (Proposition 1's
    left-hand side): two linear programs per cell, one parametrised cvxpy model."""
    x = cp.Variable(cs.n_cells)
    c = cp.Parameter(cs.n_cells)
    prob = cp.Problem(cp.Maximize(c @ x), reference_constraints(cs, x))
    out = []
    for j in cells:
        ends = []
        for sign in (1.0, -1.0):
            e = np.zeros(cs.n_cells)
            e[j] = sign
            c.value = e
            _solve(prob)
            if prob.status not in ("optimal", "optimal_inaccurate"):
                raise AssertionError(f"range of cell {j}: cvxpy status {prob.status}")
            ends.append(sign * float(prob.value))
        out.append(ends[0] - ends[1])
    return np.array(out)


def objective(x: np.ndarray) -> float:
    return float(np.sum((x - 0.5) ** 2))


def max_violation(cs: ConstraintSet, x: np.ndarray) -> float:
    """Largest violation of any constraint of ``cs`` at ``x`` (slow loop, for tests)."""
    worst = max(0.0, float(np.max(-x)), float(np.max(x - 1.0)))
    seen = ~np.isnan(cs.exact)
    if seen.any():
        worst = max(worst, float(np.max(np.abs(x[seen] - cs.exact[seen]))))
    for ab in cs.abstractions:
        for i in range(ab.k):
            xi = x[ab.members(i)]
            mean = float(xi.mean())
            worst = max(worst, abs(mean - ab.mean[i]) - ab.mean_tol)
            if ab.variance is None:
                continue
            if ab.mean_tol == 0.0 and ab.var_tol == 0.0:
                spread = float(np.mean((xi - ab.mean[i]) ** 2))
            else:
                spread = float(np.mean((xi - mean) ** 2))
            worst = max(worst, spread - ab.variance[i] - ab.var_tol)
    return worst


# -- generators ---------------------------------------------------------------


def smooth_map(rng: np.random.Generator, shape: tuple[int, int], *,
               sigma: float = 2.0) -> np.ndarray:
    """A random smooth map in [0, 1] with flat saturated regions at 0 and 1."""
    noise = ndimage.gaussian_filter(rng.standard_normal(shape), sigma=sigma, mode="wrap")
    noise = (noise - noise.mean()) / (noise.std() + 1e-12)
    return np.clip(0.5 + 0.45 * noise, 0.0, 1.0)


def random_partition(rng: np.random.Generator, size: tuple[int, int] = WINDOW) -> list[list[int]]:
    """Random groups of a window (window-local row-major indices); some cells may be left out.

    Kinds: full resolution, rows, columns, whole window, random Voronoi blobs (with a
    left-out border sometimes).
    """
    h, w = size
    kind = rng.integers(0, 6)
    q = np.arange(h * w).reshape(h, w)
    if kind == 0:
        return [[int(c)] for c in q.ravel()]
    if kind == 1:
        return [list(map(int, r)) for r in q]
    if kind == 2:
        return [list(map(int, c)) for c in q.T]
    if kind == 3:
        return [list(map(int, q.ravel()))]
    k = int(rng.integers(2, 16))
    seeds = rng.integers(0, [h, w], size=(k, 2))
    rr, cc = np.mgrid[0:h, 0:w]
    d = (rr[..., None] - seeds[:, 0]) ** 2 + (cc[..., None] - seeds[:, 1]) ** 2
    label = np.argmin(d + 0.1 * rng.random(d.shape), axis=-1)
    if kind == 5:
        label[0, :] = label[-1, :] = label[:, 0] = label[:, -1] = -1
    groups = [list(map(int, q[label == g])) for g in range(k)]
    return [g for g in groups if g]


def window_abstraction(
    x: np.ndarray,
    shape: tuple[int, int],
    center: tuple[int, int],
    groups: list[list[int]],
    *,
    variance: bool = True,
    quantum: float = 0.0,
    var_quantum: float = 0.0,
    t: int = -1,
    sender: int = -1,
) -> Abstraction:
    """Compress the true map ``x`` (flat) on the window at ``center`` with ``groups``.

    With ``quantum`` > 0 the means are rounded to multiples of ``quantum`` (and the
    variances to ``var_quantum``), with half-step tolerances, as a uniform quantiser does.
    """
    win = window_indices(center, WINDOW, shape)
    cells = np.concatenate([win[np.asarray(g)] for g in groups])
    group = np.concatenate([np.full(len(g), i) for i, g in enumerate(groups)])
    vals = x[cells]
    sizes = np.bincount(group)
    mean = np.bincount(group, weights=vals) / sizes
    var = np.bincount(group, weights=(vals - mean[group]) ** 2) / sizes
    mean_tol = var_tol = 0.0
    if quantum > 0:
        mean = np.clip(np.round(mean / quantum) * quantum, 0.0, 1.0)
        var = np.clip(np.round(var / var_quantum) * var_quantum, 0.0, 0.25)
        mean_tol = quantum / 2 * (1 + 1e-9)
        var_tol = var_quantum / 2 * (1 + 1e-9)
    return Abstraction(
        theta=0, cells=cells, group=group, mean=mean, variance=var if variance else None,
        mean_tol=mean_tol, var_tol=var_tol, sender=sender, t=t,
    )


def random_walk(
    rng: np.random.Generator, shape: tuple[int, int], steps: int,
    start: tuple[int, int] | None = None,
) -> list[tuple[int, int]]:
    """Centres of a 4-connected random walk (with stays) whose 7 x 7 window always fits."""
    h, w = WINDOW
    if start is None:
        start = (int(rng.integers(h // 2, shape[0] - h // 2)),
                 int(rng.integers(w // 2, shape[1] - w // 2)))
    path = [start]
    moves = [(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)]
    while len(path) < steps:
        dr, dc = moves[int(rng.integers(0, 5))]
        nxt = (path[-1][0] + dr, path[-1][1] + dc)
        if window_fits(nxt, WINDOW, shape):
            path.append(nxt)
    return path


@dataclass
class Case:
    truth: np.ndarray
    shape: tuple[int, int]
    cs: ConstraintSet


def make_case(
    seed: int,
    *,
    shape: tuple[int, int] = (24, 24),
    sensors: int = 3,
    steps: int = 8,
    quantum: float = 0.0,
    var_quantum: float = 0.0,
    variance: bool = True,
    observe: int = 0,
) -> Case:
    """Seeded case: ``sensors`` random walks of ``steps`` windows with random partitions,
    plus ``observe`` exactly observed 5 x 5 Actor views (flat map indices)."""
    rng = np.random.default_rng(seed)
    truth = smooth_map(rng, shape).ravel()
    cs = ConstraintSet(truth.size)
    for s in range(sensors):
        for t, centre in enumerate(random_walk(rng, shape, steps)):
            cs.add(window_abstraction(
                truth, shape, centre, random_partition(rng), variance=variance,
                quantum=quantum, var_quantum=var_quantum, t=t, sender=s,
            ))
    for _ in range(observe):
        centre = (int(rng.integers(2, shape[0] - 2)), int(rng.integers(2, shape[1] - 2)))
        cells = window_indices(centre, (5, 5), shape)
        cs.observe_exact(cells, truth[cells])
    return Case(truth=truth, shape=shape, cs=cs)

"""The decoder, Eq. (decod_paper): ``xhat = argmin ||x - 1/2||^2`` over the received sets.

The feasible set is the intersection of every received abstraction's set
Eq. (constraints_abstraction), exact or quantised, the exact observations and the box
``0 <= x <= 1`` (map values in [0, 1], variances in value units squared). Infeasible data
give ``DecodeStatus.INFEASIBLE``, never an exception; the steps of the solve are listed in
:func:`decode`. The encoder's growing, cached form is
:class:`common.decoding.incremental.IncrementalDecoder`.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from dataclasses import dataclass
from enum import Enum

import numpy as np

from common.constraints import ConstraintSet
from common.decoding.components import Problem, assemble, bad_components, component_keys, subset
from common.decoding.conic import solve_ball_projection_lazily
from common.decoding.deduce import (
    INFEAS_TOL,
    DecodeError,
    Table,
    deduce,
    drop_duplicates,
    table,
    verify_fixed,
)
from common.decoding.newton import active_set_newton
from common.decoding.projection import ActiveSet, BallProjection, Multipliers, project_affine
from common.decoding.solver import SolverStatus

__all__ = ["DecodeError", "DecodeResult", "DecodeStatus", "clarabel_calls", "decode"]

_CACHE_MAX = 4096
# Clarabel's tolerances tightened from 1e-8 to 1e-10: exact components left to Clarabel have
# no strictly feasible point, and at 1e-8 their answers are off by ~1e-6 (measured).
CLARABEL_SETTINGS: dict[str, object] = {
    "tol_gap_abs": 1e-10,
    "tol_gap_rel": 1e-10,
    "tol_feas": 1e-10,
}


class DecodeStatus(Enum):
    """Outcome of a decode; the worst over all components."""

    OPTIMAL = "optimal"
    ALMOST_OPTIMAL = "almost_optimal"
    NUMERICAL_ERROR = "numerical_error"
    MAX_ITER = "max_iter"
    INFEASIBLE = "infeasible"


STATUS_RANK = {s: r for r, s in enumerate(DecodeStatus)}
_FROM_SOLVER = {
    SolverStatus.OPTIMAL: DecodeStatus.OPTIMAL,
    SolverStatus.ALMOST_OPTIMAL: DecodeStatus.ALMOST_OPTIMAL,
    SolverStatus.INFEASIBLE: DecodeStatus.INFEASIBLE,
    SolverStatus.NUMERICAL_ERROR: DecodeStatus.NUMERICAL_ERROR,
    SolverStatus.MAX_ITER: DecodeStatus.MAX_ITER,
}


@dataclass(frozen=True)
class DecodeResult:
    """``xhat`` (N,) in [0, 1] and how it was found.

    ``n_components``: components left after the deductions; of those solved in this
    call, ``n_fast_path`` were certified projections, ``n_newton`` certified by the
    active-set Newton method, ``n_solver_calls`` went to Clarabel; ``n_cached`` were
    reused. ``messages`` names what is infeasible or failed (empty when all is optimal).
    """

    xhat: np.ndarray
    status: DecodeStatus
    n_components: int
    n_solver_calls: int
    n_fast_path: int
    messages: tuple[str, ...] = ()
    n_newton: int = 0  # components certified after the active-set Newton solve
    n_cached: int = 0  # components reused from the cache (IncrementalDecoder)


# -- steps 4-5 on the components -------------------------------------------------


def _fast_path(p: Problem, _x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Step 4: projection onto the mean equalities; certified where the box and cones hold."""
    b = p.bp
    x, w = project_affine(b.G, b.u, b.c)
    zero = Multipliers(w, np.zeros(b.n), np.zeros(b.cone.size))
    return x, ~bad_components(p, x, zero)


def _newton_path(p: Problem, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Step 4b: the active-set Newton method from what ``x0`` violates, certified by the
    KKT residuals."""
    res = active_set_newton(p.bp, x0, ActiveSet.violated(p.bp, x0))
    return res.x, ~bad_components(p, res.x, res.multipliers)


def _clarabel_path(
    p: Problem, x0: np.ndarray, keep: np.ndarray
) -> tuple[np.ndarray, DecodeStatus]:
    """Step 5: Clarabel on one component, with cone generation from the cones ``keep``
    and those ``x0`` violates."""
    seed = keep | ActiveSet.violated(p.bp, x0).cones
    sol, _ = solve_ball_projection_lazily(p.bp, seed, settings=CLARABEL_SETTINGS)
    return np.clip(np.nan_to_num(sol.x, nan=0.5), p.bp.lo, p.bp.hi), _FROM_SOLVER[sol.status]


@contextlib.contextmanager
def clarabel_calls() -> Iterator[list[tuple[BallProjection, np.ndarray, float]]]:
    """Within the block, every component the decoder gives Clarabel (step 5) is recorded
    as ``(problem, answer, seconds)`` in the yielded list (for benchmarks and tests)."""
    global _clarabel_path
    seen: list[tuple[BallProjection, np.ndarray, float]] = []
    original = _clarabel_path

    def recording(p: Problem, x0: np.ndarray, keep: np.ndarray):
        t0 = time.perf_counter()
        x, status = original(p, x0, keep)
        seen.append((p.bp, x.copy(), time.perf_counter() - t0))
        return x, status

    _clarabel_path = recording
    try:
        yield seen
    finally:
        _clarabel_path = original


@dataclass
class _Tally:
    fast: int = 0
    newton: int = 0
    calls: int = 0
    cached: int = 0


def _solve_components(
    p: Problem,
    todo: np.ndarray,
    x: np.ndarray,
    status: list,
    tally: _Tally,
    messages: list[str],
    warm: Warm | None,
) -> None:
    """Steps 4-5 on the components ``todo``; fills ``x`` (per variable) and ``status``.

    Exact components (equality rows only): the affine projection, then the active-set
    Newton method from what it violates. The others (interval rows) and what is still
    uncertified: Clarabel, seeded with the cones active in ``warm``'s solution.
    """
    sub = p if todo.all() else subset(p, todo)
    xs = np.clip(sub.bp.c, sub.bp.lo, sub.bp.hi)
    keep = np.zeros(sub.cgid.size, dtype=bool)
    if warm is not None:
        xs = np.clip(warm.x[sub.vcell], sub.bp.lo, sub.bp.hi)
        known = sub.cgid < warm.cone_active.size
        keep[known] = warm.cone_active[sub.cgid[known]]

    left = todo & (np.bincount(p.rcomp, weights=p.bp.l < p.bp.u, minlength=p.n_comp) == 0)
    clarabel = todo & ~left
    for path, counter in ((_fast_path, "fast"), (_newton_path, "newton")):
        if not left.any():
            break
        part = left[sub.vcomp]
        one = sub if part.all() else subset(sub, left)
        xk, ok = path(one, xs[part])
        xs[part] = xk
        setattr(tally, counter, getattr(tally, counter) + int(np.sum(ok & left)))
        left &= ~ok
    for k in np.flatnonzero(left | clarabel):
        mask = np.arange(p.n_comp) == k
        one = subset(sub, mask)
        part = sub.vcomp == k
        xs[part], status[k] = _clarabel_path(one, xs[part], keep[mask[sub.ccomp]])
        tally.calls += 1
        if status[k] not in (DecodeStatus.OPTIMAL, DecodeStatus.ALMOST_OPTIMAL):
            messages.append(
                f"component {k} ({one.bp.n} cells, e.g. cell "
                f"{int(one.vcell[0])}): Clarabel ended {status[k].value}"
            )
    x[todo[p.vcomp]] = xs


@dataclass(frozen=True)
class Warm:
    """What a decode of a set learnt: ``xhat``, the cones held tightly (by table row),
    the values the deductions fixed (NaN elsewhere), the component of every free cell
    (-1 elsewhere) and each component's status."""

    x: np.ndarray
    cone_active: np.ndarray
    fixed: np.ndarray
    comp: np.ndarray
    comp_status: tuple[DecodeStatus, ...]
    infeasible: bool


def _spans(p: Problem) -> list[np.ndarray]:
    """The variables of each component, in order (what the cache stores per component)."""
    by_comp = np.argsort(p.vcomp, kind="stable")
    count = np.bincount(p.vcomp, minlength=p.n_comp)
    ends = np.cumsum(count)
    return [by_comp[a:b] for a, b in zip((ends - count).tolist(), ends.tolist(), strict=True)]


def solve_table(
    tab: Table, exact: np.ndarray, cache: dict[bytes, tuple] | None, warm: Warm | None = None
) -> tuple[DecodeResult, Warm]:
    """Steps 1-5 of :func:`decode` on ``tab`` with the exact observations ``exact``; the
    result and what it learnt (``cache``: component solutions by content key)."""
    messages: list[str] = []
    xhat = _prior(exact, messages)
    if tab.n_groups == 0:
        return _unconstrained(xhat, exact, messages)
    tab, p, ids, val = _reduce(tab, exact, messages)
    worst = DecodeStatus.INFEASIBLE if messages else DecodeStatus.OPTIMAL
    xhat[ids] = np.where(np.isnan(val), 0.5, val)
    x, status, tally = _solve_cached(p, cache, warm, messages)
    xhat[p.vcell] = x
    for st in set(status):
        worst = max(worst, st, key=STATUS_RANK.__getitem__)
    active = _active_cones(p, x, tab.n_groups)
    result = DecodeResult(
        xhat,
        worst,
        p.n_comp,
        tally.calls,
        tally.fast,
        tuple(messages),
        n_newton=tally.newton,
        n_cached=tally.cached,
    )
    fixed = exact.copy()
    fixed[ids] = val
    comp = np.full(exact.size, -1)
    comp[p.vcell] = p.vcomp
    return result, Warm(xhat, active, fixed, comp, tuple(status), bool(messages))


def _prior(exact: np.ndarray, messages: list[str]) -> np.ndarray:
    """Step 1's estimate before any abstraction: 1/2, the exact observations clipped to
    [0, 1]. Observations outside [0, 1] by more than ``INFEAS_TOL`` are named in
    ``messages``; an infinite one raises :class:`DecodeError`."""
    xhat = np.full(exact.size, 0.5)
    seen = ~np.isnan(exact)
    xhat[seen] = np.clip(exact[seen], 0.0, 1.0)
    if np.any(np.isinf(exact)):
        raise DecodeError("exact observations must be finite (NaN marks unobserved cells)")
    out = seen & ((exact < -INFEAS_TOL) | (exact > 1.0 + INFEAS_TOL))
    if out.any():
        messages.append(
            f"{int(out.sum())} exact observation(s) outside [0, 1], e.g. cell "
            f"{int(np.flatnonzero(out)[0])}"
        )
    return xhat


def _unconstrained(
    xhat: np.ndarray, exact: np.ndarray, messages: list[str]
) -> tuple[DecodeResult, Warm]:
    """The decode of the exact observations alone (no abstraction): ``xhat`` itself,
    infeasible when ``messages`` names an observation outside [0, 1]."""
    if not messages:
        return DecodeResult(xhat, DecodeStatus.OPTIMAL, 0, 0, 0), Warm(
            xhat, np.zeros(0, bool), exact.copy(), np.full(exact.size, -1), (), False
        )
    return DecodeResult(xhat, DecodeStatus.INFEASIBLE, 0, 0, 0, tuple(messages)), Warm(
        xhat, np.zeros(0, bool), exact.copy(), np.full(exact.size, -1), (), True
    )


def _reduce(
    tab: Table, exact: np.ndarray, messages: list[str]
) -> tuple[Table, Problem, np.ndarray, np.ndarray]:
    """Steps 1-3: duplicates dropped, the exact deductions to a fixpoint, the QP left.
    Returns the table without duplicates, the QP, the cells the table names (``ids``)
    and their values (NaN where still free)."""
    tab = drop_duplicates(tab)
    ids, cl = np.unique(tab.cells, return_inverse=True)
    val = exact[ids].copy()
    deduce(tab, cl, val, ids, messages)
    verify_fixed(tab, cl, val, messages)
    return tab, assemble(tab, cl, val, ids, messages), ids, val


def _solve_cached(
    p: Problem, cache: dict[bytes, tuple] | None, warm: Warm | None, messages: list[str]
) -> tuple[np.ndarray, list[DecodeStatus], _Tally]:
    """Steps 4-5 on every component of ``p``, those found in ``cache`` (by content key)
    taken from it and the others stored in it. Returns the value of every variable, each
    component's status and the tally of how they were found."""
    status = [DecodeStatus.OPTIMAL] * p.n_comp
    x = np.full(p.bp.n, 0.5)
    todo = np.ones(p.n_comp, dtype=bool)
    tally = _Tally()
    keys = component_keys(p) if cache is not None else []
    span = _spans(p) if cache is not None else []
    for k, key in enumerate(keys):
        hit = cache.get(key)
        if hit is not None:
            x[span[k]], status[k] = hit
            todo[k] = False
            tally.cached += 1
    if todo.any():
        _solve_components(p, todo, x, status, tally, messages, warm)
        if cache is not None:
            if len(cache) > _CACHE_MAX:
                cache.clear()
            for k in np.flatnonzero(todo):
                cache[keys[k]] = (x[span[k]].copy(), status[k])
    return x, status, tally


def _active_cones(p: Problem, x: np.ndarray, n_groups: int) -> np.ndarray:
    """By table row: the variance cones that hold with equality at ``x`` (to 1e-7 value
    units), the seed of a later decode's cone generation (:class:`Warm`)."""
    v = p.bp.cone_vectors(x)
    nv = np.sqrt(np.bincount(p.bp.cone, weights=v * v, minlength=p.cgid.size))
    active = np.zeros(n_groups, dtype=bool)
    active[p.cgid[nv >= p.bp.radius - 1e-7]] = True
    return active


def decode(cs: ConstraintSet) -> DecodeResult:
    """Eq. (decod_paper) over ``cs`` (every abstraction, the exact observations, the box).

    Per compressed cell ``i`` (members ``j in i``, size ``N_i``): exact mode
    (``mean_tol == var_tol == 0``) ``A_i x = o_i`` and ``(1/N_i) sum_j (x_j - o_i)^2 <= V_i``
    (the centred form of the paper's ``x^T diag(A_i) x <= o_i^2 + V_i``, equivalent given
    the equality); quantised ``|A_i x - o_i| <= mean_tol`` and
    ``(1/N_i) ||x_i - m_i 1||^2 <= V_i + var_tol`` with ``m_i = A_i x`` (a second-order
    cone the true map always satisfies); ``variance is None``: the mean constraint only.
    The solve:

    1. cells in no constraint stay 1/2; exactly observed cells are fixed; a quantised
       compressed cell received twice with the same members and values counts once
       (:func:`common.decoding.deduce.drop_duplicates`; exact ones are kept);
    2. exact deductions (:mod:`common.decoding.deduce`) to a fixpoint: an exact group with
       ``V_i <= ZERO_VARIANCE`` is constant ``o_i``; an exact group with one free cell left
       fixes it; contradictions (a cell pinned to two values, a fully fixed group off its
       mean or over its variance, a value outside [0, 1]) beyond ``INFEAS_TOL`` are
       infeasible;
    3. the rest splits into connected components (compressed cells sharing free cells;
       :func:`common.decoding.components.assemble`, where a quantised group with one free
       cell left becomes a box bound on that cell);
    4. components with only exact means: the minimum-norm projection of 1/2 onto the mean
       equalities (:func:`common.decoding.projection.project_affine`), *certified* when the box and
       every variance cone hold at it (the KKT conditions with zero multipliers on them,
       :func:`common.decoding.projection.kkt_residuals` to ``CERT_TOL``); those it does not certify
       go to the active-set Newton method from what the projection violates
       (:func:`common.decoding.newton.active_set_newton`), certified the same way;
    5. the rest (quantised means, uncertified) goes to Clarabel through
       :func:`common.decoding.conic.solve_ball_projection_lazily`: cones are added as
       the answer violates them, so only the binding ones reach the solver, and with
       quantised means interchangeable cells
       (:func:`common.decoding.conic.symmetry_classes`) share one unknown; tolerances
       ``CLARABEL_SETTINGS`` (1e-10).

    Infeasible data give ``DecodeStatus.INFEASIBLE`` with messages naming the abstractions
    or component, never an exception; malformed input (NaN or negative data, an infinite
    exact observation) raises :class:`DecodeError`.
    """
    return solve_table(table(cs.abstractions), cs.exact, None)[0]

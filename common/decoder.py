"""The decoder, Eq. (decod_paper): ``xhat = argmin ||x - 1/2||^2`` over the received sets.

The feasible set is the intersection of every received abstraction's set
Eq. (constraints_abstraction), the exact observations ``x_j = o_j`` and the box
``0 <= x <= 1``. Per compressed cell ``i`` (members ``j in i``, size ``N_i``):

* exact mode (``mean_tol == var_tol == 0``): ``A_i x = o_i`` and
  ``(1/N_i) sum_j (x_j - o_i)^2 <= V_i`` (the centred form of the paper's
  ``x^T diag(A_i) x <= o_i^2 + V_i``, equivalent given the equality);
* quantised: ``|A_i x - o_i| <= mean_tol`` and ``(1/N_i) ||x_i - m_i 1||^2 <= V_i + var_tol``
  with ``m_i = A_i x`` (a second-order cone; the true map always satisfies it);
* ``variance is None``: only the mean constraint.

Map values are in [0, 1], variances in value units squared. The solve exploits
the structure:

1. cells in no constraint stay 1/2; exactly observed cells are fixed;
2. exact deductions to a fixpoint: an exact group with ``V_i <= ZERO_VARIANCE`` is
   constant ``o_i``; an exact group with one free cell left fixes it; a quantised group
   with one free cell left becomes a box bound on that cell; contradictions (a cell
   pinned to two values, a fully fixed group off its mean or over its variance, a
   value outside [0, 1]) beyond ``INFEAS_TOL`` are reported as infeasible;
3. the rest splits into connected components (compressed cells sharing free cells);
4. fast path, for components with only exact means: the minimum-norm projection of
   1/2 onto the mean equalities (:func:`common.solver.project_affine`), *certified*
   when the box and every variance cone hold at it (the KKT conditions with zero
   multipliers on them, checked by :func:`common.solver.kkt_residuals` to ``CERT_TOL``);
   then, for those it does not certify, the active-set Newton method from what the
   projection violates (:func:`common.solver.active_set_newton`), certified the same way;
5. what remains (components with quantised means, and uncertified ones) goes to Clarabel
   through :func:`common.solver.solve_ball_projection_lazily`: cones are added as the
   answer violates them, so only the binding ones reach the solver. Tolerances
   ``CLARABEL_SETTINGS`` (1e-10, see there).

Infeasible input gives ``DecodeStatus.INFEASIBLE`` with messages naming the
abstractions or component, never an exception. :class:`IncrementalDecoder`
caches component solutions by content; ``decode_with(candidate)`` re-solves only
the components the candidate touches (the values the set's deductions fixed enter
as exact observations) and seeds Clarabel with the cones found binding before.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from enum import Enum

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from common.constraints import Abstraction, ConstraintSet
from common.errors import TdeError
from common.solver import (
    ActiveSet,
    BallProjection,
    Multipliers,
    SolverStatus,
    active_set_newton,
    kkt_residuals,
    project_affine,
    solve_ball_projection_lazily,
)
from common.uncertainty import bound_from_interval, observe, tighten

ZERO_VARIANCE = 1e-16  # exact V_i at or below this pins the group (moves x by <= sqrt(N V))
CERT_TOL = 1e-9  # feasibility / multiplier-sign tolerance of the fast-path certificate
INFEAS_TOL = 1e-7  # a deduced contradiction larger than this is reported as infeasible
_CACHE_MAX = 4096
# Clarabel's gap and feasibility tolerances tightened from 1e-8 to 1e-10: the components
# left to Clarabel have no strictly feasible point, and at 1e-8 their answers are off by
# ~1e-6 (measured against tighter solves); 1e-10 costs ~5% more time.
CLARABEL_SETTINGS: dict[str, object] = {
    "tol_gap_abs": 1e-10,
    "tol_gap_rel": 1e-10,
    "tol_feas": 1e-10,
}


class DecodeError(TdeError, ValueError):
    """Decoder input that is malformed (not merely infeasible): NaN or negative data."""


class DecodeStatus(Enum):
    """Outcome of a decode; the worst over all components."""

    OPTIMAL = "optimal"
    ALMOST_OPTIMAL = "almost_optimal"
    NUMERICAL_ERROR = "numerical_error"
    MAX_ITER = "max_iter"
    INFEASIBLE = "infeasible"


_RANK = {s: r for r, s in enumerate(DecodeStatus)}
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


# -- the compressed cells of many abstractions, concatenated ---------------------


@dataclass(frozen=True, eq=False)
class _Table:
    cells: np.ndarray  # (M,) flat map index of each member entry
    gid: np.ndarray  # (M,) compressed cell (row of the table) of each entry
    size: np.ndarray  # (G,) N_i
    mean: np.ndarray  # (G,) o_i
    var: np.ndarray  # (G,) V_i, NaN when not transmitted
    mean_tol: np.ndarray  # (G,)
    var_tol: np.ndarray  # (G,)
    src: np.ndarray  # (G,) index of the abstraction the row came from
    sub: np.ndarray  # (G,) compressed cell number i inside that abstraction

    @property
    def n_groups(self) -> int:
        return int(self.size.size)


def _table(abstractions: list[Abstraction], first: int = 0) -> _Table:
    """The compressed cells of ``abstractions`` (numbered from ``first``), validated."""
    if not abstractions:
        z, zi = np.zeros(0), np.zeros(0, dtype=np.int64)
        return _Table(zi, zi, z, z, z, z, z, zi, zi)
    k = np.array([ab.k for ab in abstractions])
    offsets = np.cumsum(k) - k
    tab = _Table(
        cells=np.concatenate([ab.cells for ab in abstractions]),
        gid=np.concatenate([ab.group + o for ab, o in zip(abstractions, offsets, strict=True)]),
        size=np.concatenate([ab.sizes for ab in abstractions]).astype(np.float64),
        mean=np.concatenate([ab.mean for ab in abstractions]),
        var=np.concatenate(
            [np.full(ab.k, np.nan) if ab.variance is None else ab.variance for ab in abstractions]
        ),
        mean_tol=np.repeat([float(ab.mean_tol) for ab in abstractions], k),
        var_tol=np.repeat([float(ab.var_tol) for ab in abstractions], k),
        src=np.repeat(np.arange(first, first + k.size), k),
        sub=np.arange(int(k.sum())) - np.repeat(offsets, k),
    )
    _check(tab, abstractions, first)
    return tab


def _one_table(ab: Abstraction, index: int) -> _Table:
    return _table([ab], index)


def _check(tab: _Table, abstractions: list[Abstraction], first: int) -> None:
    """DecodeError naming the first abstraction with NaN or negative data."""
    bad = ~(
        np.isfinite(tab.mean)
        & ~(tab.var < 0)
        & ~np.isinf(tab.var)
        & np.isfinite(tab.mean_tol)
        & (tab.mean_tol >= 0)
        & np.isfinite(tab.var_tol)
        & (tab.var_tol >= 0)
    )
    if not bad.any():
        return
    index = int(tab.src[np.argmax(bad)])
    ab = abstractions[index - first]
    raise DecodeError(
        f"abstraction #{index} (sender {ab.sender}, t {ab.t}, theta {ab.theta}): means must "
        f"be finite, variances finite and >= 0, mean_tol and var_tol finite and >= 0"
    )


def _concat(parts: list[_Table]) -> _Table:
    offsets = np.cumsum([0] + [p.n_groups for p in parts[:-1]])
    gid = np.concatenate([p.gid + o for p, o in zip(parts, offsets, strict=True)])
    cat = {
        f: np.concatenate([getattr(p, f) for p in parts])
        for f in ("cells", "size", "mean", "var", "mean_tol", "var_tol", "src", "sub")
    }
    return _Table(gid=gid, **cat)


# -- step 2: exact deductions -----------------------------------------------------


def _name(tab: _Table, g: int) -> str:
    return f"abstraction #{int(tab.src[g])} compressed cell {int(tab.sub[g])}"


def _assign(
    val: np.ndarray,
    cells: np.ndarray,
    values: np.ndarray,
    groups: np.ndarray,
    tab: _Table,
    ids: np.ndarray,
    messages: list[str],
) -> None:
    """Fix ``val[cells] = values``, reporting two different values for one cell."""
    if cells.size == 0:
        return
    order = np.argsort(cells, kind="stable")
    cells, values, groups = cells[order], values[order], groups[order]
    start = np.flatnonzero(np.r_[True, cells[1:] != cells[:-1]])
    vmin = np.minimum.reduceat(values, start)
    vmax = np.maximum.reduceat(values, start)
    uc = cells[start]
    old = val[uc]
    lo = np.fmin(vmin, old)
    hi = np.fmax(vmax, old)
    for b in np.flatnonzero(hi - lo > INFEAS_TOL)[:3]:
        messages.append(
            f"cell {int(ids[uc[b]])} is pinned to both {lo[b]:.6g} and "
            f"{hi[b]:.6g} ({_name(tab, int(groups[start[b]]))})"
        )
    val[uc] = np.where(np.isnan(old), values[start], old)


def _deduce(
    tab: _Table, cl: np.ndarray, val: np.ndarray, ids: np.ndarray, messages: list[str]
) -> None:
    """Step 2 in place on ``val`` (local cells, NaN = free): fix what the data pins."""
    exact = tab.mean_tol == 0.0
    zero = exact & (tab.var_tol == 0.0) & (tab.var <= ZERO_VARIANCE)  # NaN compares False
    e = zero[tab.gid]
    _assign(val, cl[e], tab.mean[tab.gid[e]], tab.gid[e], tab, ids, messages)
    G = tab.n_groups
    while True:
        free_e = np.isnan(val[cl])
        nfree = np.bincount(tab.gid, weights=free_e, minlength=G)
        pick = exact & (nfree == 1)
        if not pick.any():
            return
        sfix = np.bincount(tab.gid, weights=np.where(free_e, 0.0, val[cl]), minlength=G)
        e = free_e & pick[tab.gid]
        g = tab.gid[e]
        _assign(val, cl[e], tab.size[g] * tab.mean[g] - sfix[g], g, tab, ids, messages)


def _verify_fixed(tab: _Table, cl: np.ndarray, val: np.ndarray, messages: list[str]) -> None:
    """Check compressed cells whose members are all fixed, and the box on fixed cells."""
    G = tab.n_groups
    v = val[cl]
    free_e = np.isnan(v)
    nfree = np.bincount(tab.gid, weights=free_e, minlength=G)
    vz = np.where(free_e, 0.0, v)
    mean_x = np.bincount(tab.gid, weights=vz, minlength=G) / tab.size
    done = (nfree == 0) & (np.bincount(tab.gid, minlength=G) > 0)
    bad_mean = done & (np.abs(mean_x - tab.mean) - tab.mean_tol > INFEAS_TOL)
    exact = (tab.mean_tol == 0.0) & (tab.var_tol == 0.0)
    centre = np.where(exact, tab.mean, mean_x)
    dev = np.where(free_e, 0.0, (vz - centre[tab.gid]) ** 2)
    spread = np.bincount(tab.gid, weights=dev, minlength=G) / tab.size
    bad_var = (done | (exact & (nfree > 0))) & (spread - tab.var - tab.var_tol > INFEAS_TOL)
    for g in np.flatnonzero(bad_mean)[:3]:
        messages.append(
            f"{_name(tab, int(g))}: mean {tab.mean[g]:.6g} contradicts the fixed "
            f"cells (mean {mean_x[g]:.6g})"
        )
    for g in np.flatnonzero(bad_var)[:3]:
        messages.append(
            f"{_name(tab, int(g))}: variance {tab.var[g]:.6g} is below the spread "
            f"{spread[g]:.6g} of the fixed cells"
        )
    fixed = ~np.isnan(val)
    out = fixed & ((val < -INFEAS_TOL) | (val > 1.0 + INFEAS_TOL))
    if out.any():
        messages.append(
            f"{int(out.sum())} fixed cell(s) fall outside [0, 1], e.g. value "
            f"{val[np.flatnonzero(out)[0]]:.6g}"
        )
    val[fixed] = np.clip(val[fixed], 0.0, 1.0)


# -- steps 3-5: the QP left after the deductions -----------------------------------


@dataclass(frozen=True, eq=False)
class _Problem:
    """The QP left after the deductions, with the component of every row, cell and cone."""

    bp: BallProjection
    vcell: np.ndarray  # (n,) flat map index of each variable
    vcomp: np.ndarray
    rcomp: np.ndarray
    ccomp: np.ndarray
    n_comp: int
    cgid: np.ndarray  # (C,) table row (compressed cell) of each cone


def _assemble(
    tab: _Table, cl: np.ndarray, val: np.ndarray, ids: np.ndarray, messages: list[str]
) -> _Problem:
    """Mean rows ``o_i - tol <= A_i x <= o_i + tol`` for compressed cells with two or more
    free cells, box bounds from those with one, a cone per compressed cell of size > 1."""
    G = tab.n_groups
    gid = tab.gid
    fv = np.isnan(val)
    nv = int(fv.sum())
    vidx = np.full(val.size, -1)
    vidx[fv] = np.arange(nv)
    free_e, ev = fv[cl], vidx[cl]
    nfree = np.bincount(gid, weights=free_e, minlength=G)
    sfix = np.bincount(gid, weights=np.where(free_e, 0.0, val[cl]), minlength=G)
    rem = nfree > 0
    lo_g = tab.mean - tab.mean_tol - sfix / tab.size
    hi_g = tab.mean + tab.mean_tol - sfix / tab.size
    lo, hi = np.zeros(nv), np.ones(nv)
    e = free_e & (rem & (nfree == 1) & (tab.mean_tol > 0))[gid]
    np.maximum.at(lo, ev[e], tab.size[gid[e]] * lo_g[gid[e]])
    np.minimum.at(hi, ev[e], tab.size[gid[e]] * hi_g[gid[e]])
    if np.any(lo - hi > INFEAS_TOL):
        j = int(np.argmax(lo - hi))
        messages.append(
            f"cell {int(ids[fv][j])}: the means bound it to the empty interval "
            f"[{lo[j]:.6g}, {hi[j]:.6g}]"
        )
    lo, hi = np.minimum(lo, hi), np.maximum(lo, hi)
    rows = np.flatnonzero(rem & (nfree >= 2))
    e = free_e & _member(rows, G)[gid]
    rrow = _renumber(rows, G)[gid[e]]
    Gm = sp.csr_matrix((1.0 / tab.size[gid[e]], (rrow, ev[e])), shape=(rows.size, nv))
    cones = np.flatnonzero(rem & ~np.isnan(tab.var) & (tab.size > 1))
    ec = _member(cones, G)[gid]
    cone = _renumber(cones, G)[gid[ec]]
    radius = np.sqrt(tab.size * (tab.var + tab.var_tol))
    bp = BallProjection(
        c=np.full(nv, 0.5),
        lo=lo,
        hi=hi,
        G=Gm,
        l=lo_g[rows],
        u=hi_g[rows],
        cone=cone,
        var=ev[ec],
        val=np.where(free_e[ec], 0.0, val[cl[ec]]),
        centre=np.where(tab.mean_tol == 0.0, tab.mean, np.nan)[cones],
        radius=radius[cones],
        **_implied_box(tab, gid[ec], ev[ec], nfree, radius, nv),
    )
    # components: a bipartite graph of the variables and the compressed cells left
    remg = np.flatnonzero(rem)
    e = free_e & rem[gid]
    a, b = ev[e], nv + _renumber(remg, G)[gid[e]]
    n_nodes = nv + remg.size
    graph = sp.csr_matrix((np.ones(a.size), (a, b)), shape=(n_nodes, n_nodes))
    n_comp, label = connected_components(graph, directed=False)
    vcomp = label[:nv]
    rcomp = np.zeros(rows.size, dtype=np.int64)
    rcomp[rrow] = vcomp[ev[e & _member(rows, G)[gid]]]
    ccomp = np.zeros(cones.size, dtype=np.int64)
    live = bp.var >= 0
    ccomp[cone[live]] = vcomp[bp.var[live]]
    return _Problem(bp, ids[fv], vcomp, rcomp, ccomp, int(n_comp), cones)


def _implied_box(
    tab: _Table, g: np.ndarray, var: np.ndarray, nfree: np.ndarray, radius: np.ndarray, nv: int
) -> dict[str, np.ndarray]:
    """Eq. (x_bounds) from the cones and mean rows of the problem (``|x_j - m_i| <= r_i``,
    ``|m_i - o_i| <= mean_tol``); a quantised cell with one free member is left out, as its
    mean is the box itself."""
    use = (var >= 0) & ((tab.mean_tol[g] == 0.0) | (nfree[g] >= 2))
    g, v = g[use], var[use]
    reach = tab.mean_tol[g] + radius[g]
    lo, hi = np.full(nv, -np.inf), np.full(nv, np.inf)
    np.maximum.at(lo, v, tab.mean[g] - reach)
    np.minimum.at(hi, v, tab.mean[g] + reach)
    return {"implied_lo": lo, "implied_hi": hi}


def _member(idx: np.ndarray, n: int) -> np.ndarray:
    m = np.zeros(n, dtype=bool)
    m[idx] = True
    return m


def _renumber(idx: np.ndarray, n: int) -> np.ndarray:
    r = np.full(n, -1)
    r[idx] = np.arange(idx.size)
    return r


def _subset(p: _Problem, keep: np.ndarray) -> _Problem:
    """The components with ``keep[comp]`` (component labels are kept)."""
    b = p.bp
    vk, rk, ck = keep[p.vcomp], keep[p.rcomp], keep[p.ccomp]
    vmap = np.where(vk, np.cumsum(vk) - 1, -1)
    cmap = np.where(ck, np.cumsum(ck) - 1, -1)
    ek = ck[b.cone]
    var = b.var[ek]
    bp = BallProjection(
        c=b.c[vk],
        lo=b.lo[vk],
        hi=b.hi[vk],
        G=b.G[rk][:, vk],
        l=b.l[rk],
        u=b.u[rk],
        cone=cmap[b.cone[ek]],
        var=np.where(var >= 0, vmap[np.maximum(var, 0)], -1),
        val=b.val[ek],
        centre=b.centre[ck],
        radius=b.radius[ck],
        implied_lo=None if b.implied_lo is None else b.implied_lo[vk],
        implied_hi=None if b.implied_hi is None else b.implied_hi[vk],
    )
    return _Problem(bp, p.vcell[vk], p.vcomp[vk], p.rcomp[rk], p.ccomp[ck], p.n_comp, p.cgid[ck])


def _bad_components(p: _Problem, x: np.ndarray, m: Multipliers) -> np.ndarray:
    """Components whose KKT residuals exceed CERT_TOL (the certificate fails)."""
    row, box, cone = kkt_residuals(p.bp, x, m)
    bad = (
        np.bincount(p.rcomp, weights=row > CERT_TOL, minlength=p.n_comp)
        + np.bincount(p.vcomp, weights=box > CERT_TOL, minlength=p.n_comp)
        + np.bincount(p.ccomp, weights=cone > CERT_TOL, minlength=p.n_comp)
    )
    return bad > 0


def _fast_path(p: _Problem, _x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Step 4: projection onto the mean equalities; certified where the box and cones hold."""
    b = p.bp
    x, w = project_affine(b.G, b.u, b.c)
    zero = Multipliers(w, np.zeros(b.n), np.zeros(b.cone.size))
    return x, ~_bad_components(p, x, zero)


def _newton_path(
    p: _Problem, x0: np.ndarray, guess: ActiveSet | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Step 4b: the active-set Newton method from ``guess`` (default: what ``x0`` violates),
    certified by the KKT residuals."""
    res = active_set_newton(p.bp, x0, guess or ActiveSet.violated(p.bp, x0))
    return res.x, ~_bad_components(p, res.x, res.multipliers)


def _clarabel_path(
    p: _Problem, x0: np.ndarray, keep: np.ndarray
) -> tuple[np.ndarray, DecodeStatus]:
    """Step 5: Clarabel on one component, with cone generation from the cones ``keep``
    and those ``x0`` violates."""
    seed = keep | ActiveSet.violated(p.bp, x0).cones
    sol, _ = solve_ball_projection_lazily(p.bp, seed, settings=CLARABEL_SETTINGS)
    return np.clip(np.nan_to_num(sol.x, nan=0.5), p.bp.lo, p.bp.hi), _FROM_SOLVER[sol.status]


# -- the pipeline -------------------------------------------------------------------


def _keys(p: _Problem) -> list[bytes]:
    """Content key of each component's QP (same key, same problem, same solution)."""
    b, n = p.bp, p.n_comp
    G = b.G.tocoo()
    rrank = _rank(p.rcomp, n)
    crank = _rank(p.ccomp, n)
    parts = [
        _split(p.vcomp, n, p.vcell, b.lo, b.hi),
        _split(p.rcomp, n, b.l, b.u),
        _split(p.rcomp[G.row], n, rrank[G.row], p.vcell[G.col], G.data),
        _split(p.ccomp, n, np.nan_to_num(b.centre, nan=-1.0), b.radius),
        _split(
            p.ccomp[b.cone],
            n,
            crank[b.cone],
            np.where(b.var >= 0, p.vcell[np.maximum(b.var, 0)], -1),
            b.val,
        ),
    ]
    return [b"|".join(part[k] for part in parts) for k in range(n)]


def _rank(comp: np.ndarray, n_comp: int) -> np.ndarray:
    """Position of each item among the items of its component (in order)."""
    order = np.argsort(comp, kind="stable")
    count = np.bincount(comp, minlength=n_comp)
    first = np.cumsum(count) - count
    rank = np.empty(comp.size, dtype=np.int64)
    rank[order] = np.arange(comp.size) - first[comp[order]]
    return rank


def _split(comp: np.ndarray, n_comp: int, *arrays: np.ndarray) -> list[bytes]:
    order = np.argsort(comp, kind="stable")
    stacked = np.stack([np.asarray(a, dtype=np.float64)[order] for a in arrays], axis=1)
    cuts = np.cumsum(np.bincount(comp, minlength=n_comp))[:-1]
    return [chunk.tobytes() for chunk in np.split(stacked, cuts)]


@dataclass
class _Tally:
    fast: int = 0
    newton: int = 0
    calls: int = 0
    cached: int = 0


def _solve_components(
    p: _Problem,
    todo: np.ndarray,
    x: np.ndarray,
    status: list,
    tally: _Tally,
    messages: list[str],
    warm: _Warm | None,
) -> None:
    """Steps 4-5 on the components ``todo``; fills ``x`` (per variable) and ``status``.

    Exact components (equality rows only): the affine projection, then the active-set
    Newton method from what it violates. The others (interval rows) and what is still
    uncertified: Clarabel, polished, seeded with the cones ``warm`` found active.
    """
    sub = p if todo.all() else _subset(p, todo)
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
        one = sub if part.all() else _subset(sub, left)
        xk, ok = path(one, xs[part])
        xs[part] = xk
        setattr(tally, counter, getattr(tally, counter) + int(np.sum(ok & left)))
        left &= ~ok
    for k in np.flatnonzero(left | clarabel):
        mask = np.arange(p.n_comp) == k
        one = _subset(sub, mask)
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
class _Warm:
    """What a decode of a set learnt: ``xhat``, the cones held tightly (by table row),
    the values the deductions fixed (NaN elsewhere), the component of every free cell
    (-1 elsewhere) and each component's status."""

    x: np.ndarray
    cone_active: np.ndarray
    fixed: np.ndarray
    comp: np.ndarray
    comp_status: tuple[DecodeStatus, ...]
    infeasible: bool


def _solve(
    tab: _Table, exact: np.ndarray, cache: dict[bytes, tuple] | None, warm: _Warm | None = None
) -> tuple[DecodeResult, _Warm]:
    xhat = np.full(exact.size, 0.5)
    seen = ~np.isnan(exact)
    xhat[seen] = np.clip(exact[seen], 0.0, 1.0)
    messages: list[str] = []
    if np.any(np.isinf(exact)):
        raise DecodeError("exact observations must be finite (NaN marks unobserved cells)")
    out = seen & ((exact < -INFEAS_TOL) | (exact > 1.0 + INFEAS_TOL))
    if out.any():
        messages.append(
            f"{int(out.sum())} exact observation(s) outside [0, 1], e.g. cell "
            f"{int(np.flatnonzero(out)[0])}"
        )
    if tab.n_groups == 0 and not messages:
        return DecodeResult(xhat, DecodeStatus.OPTIMAL, 0, 0, 0), _Warm(
            xhat, np.zeros(0, bool), exact.copy(), np.full(exact.size, -1), (), False
        )
    if tab.n_groups == 0:
        return DecodeResult(xhat, DecodeStatus.INFEASIBLE, 0, 0, 0, tuple(messages)), _Warm(
            xhat, np.zeros(0, bool), exact.copy(), np.full(exact.size, -1), (), True
        )
    ids, cl = np.unique(tab.cells, return_inverse=True)
    val = exact[ids].copy()
    _deduce(tab, cl, val, ids, messages)
    _verify_fixed(tab, cl, val, messages)
    p = _assemble(tab, cl, val, ids, messages)
    status = [DecodeStatus.OPTIMAL] * p.n_comp
    worst = DecodeStatus.INFEASIBLE if messages else DecodeStatus.OPTIMAL
    xhat[ids] = np.where(np.isnan(val), 0.5, val)
    x = np.full(p.bp.n, 0.5)
    todo = np.ones(p.n_comp, dtype=bool)
    tally = _Tally()
    keys = _keys(p) if cache is not None else []
    for k, key in enumerate(keys):
        hit = cache.get(key)
        if hit is not None:
            x[p.vcomp == k], status[k] = hit
            todo[k] = False
            tally.cached += 1
    if todo.any():
        _solve_components(p, todo, x, status, tally, messages, warm)
        if cache is not None:
            if len(cache) > _CACHE_MAX:
                cache.clear()
            for k in np.flatnonzero(todo):
                cache[keys[k]] = (x[p.vcomp == k].copy(), status[k])
    xhat[p.vcell] = x
    for st in status:
        worst = max(worst, st, key=_RANK.__getitem__)
    v = p.bp.cone_vectors(x)
    nv = np.sqrt(np.bincount(p.bp.cone, weights=v * v, minlength=p.cgid.size))
    active = np.zeros(tab.n_groups, dtype=bool)
    active[p.cgid[nv >= p.bp.radius - 1e-7]] = True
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
    return result, _Warm(xhat, active, fixed, comp, tuple(status), bool(messages))


def decode(cs: ConstraintSet) -> DecodeResult:
    """Eq. (decod_paper) over ``cs`` (every abstraction, the exact observations, the box)."""
    return _solve(_table(cs.abstractions), cs.exact, None)[0]


class IncrementalDecoder:
    """A growing constraint set with cached component solutions (the encoder's use).

    ``decode_with(candidate)`` decodes the set plus one candidate abstraction without
    adding it; components whose QP the candidate does not change come from the cache.
    """

    def __init__(self, n_cells: int) -> None:
        self._cs = ConstraintSet(n_cells)
        self._parts: list[_Table] = []
        self._table: _Table | None = None
        self._cache: dict[bytes, tuple] = {}
        self._result: DecodeResult | None = None
        self._warm: _Warm | None = None
        self._binding = np.zeros(0, dtype=bool)  # cones found binding by decode_with, by row
        self._lower = np.zeros(n_cells)  # Eq. (x_bounds) of what was added, before observations
        self._upper = np.ones(n_cells)

    @property
    def constraint_set(self) -> ConstraintSet:
        """A copy of what was added so far."""
        return self._cs.copy()

    def add(self, abstraction: Abstraction) -> None:
        self._cs.add(abstraction)
        self._parts.append(_one_table(abstraction, len(self._parts)))
        tighten(self._lower, self._upper, abstraction)
        self._table = None
        self._result = None

    def observe_exact(self, cells: np.ndarray, values: np.ndarray) -> None:
        self._cs.observe_exact(cells, values)
        self._result = None

    def decode(self) -> DecodeResult:
        if self._result is None:
            self._result, self._warm = _solve(self._base(), self._cs.exact, self._cache, self._warm)
        return self._result

    def decode_with(self, candidate: Abstraction) -> DecodeResult:
        """Decode of the set with ``candidate`` added; the decoder itself is not changed."""
        probe = ConstraintSet(self._cs.n_cells)
        probe.add(candidate)  # validates the cells
        self.decode()
        w, base = self._warm, self._base()
        cand = _one_table(candidate, len(self._parts))
        if w is None or w.infeasible:
            return _solve(_concat([base, cand]), self._cs.exact, self._cache, w)[0]
        # only the components the candidate touches change; the values the deductions
        # fixed are implied by the set, so they enter as exact observations
        touched = np.unique(w.comp[candidate.cells])
        touched = touched[touched >= 0]
        keep = np.zeros(base.n_groups, dtype=bool)
        keep[base.gid[np.isin(w.comp[base.cells], touched)]] = True
        e = keep[base.gid]
        part = _Table(
            base.cells[e],
            base.gid[e],
            base.size,
            base.mean,
            base.var,
            base.mean_tol,
            base.var_tol,
            base.src,
            base.sub,
        )
        res, learnt = _solve(_concat([part, cand]), w.fixed, self._cache, self._seeded(w))
        self._binding |= learnt.cone_active[: base.n_groups]
        xhat = w.x.copy()
        cells = np.unique(np.concatenate([part.cells, cand.cells]))
        xhat[cells] = res.xhat[cells]
        worst = res.status
        for k, st in enumerate(w.comp_status):
            if k not in touched:
                worst = max(worst, st, key=_RANK.__getitem__)
        return DecodeResult(
            xhat,
            worst,
            len(w.comp_status) - touched.size + res.n_components,
            res.n_solver_calls,
            res.n_fast_path,
            res.messages,
            n_newton=res.n_newton,
            n_cached=res.n_cached,
        )

    def _seeded(self, w: _Warm) -> _Warm:
        """``w`` with the cones other candidates found binding added to Clarabel's seed."""
        n = w.cone_active.size
        if self._binding.size != n:
            grown = np.zeros(n, dtype=bool)
            grown[: min(n, self._binding.size)] = self._binding[:n]
            self._binding = grown
        return dataclasses.replace(w, cone_active=w.cone_active | self._binding)

    def uncertainty_bound(self) -> np.ndarray:
        """Eq. (bounds) of the set, as :func:`common.uncertainty.uncertainty_bound`."""
        return bound_from_interval(*observe(self._lower, self._upper, self._cs.exact))

    def uncertainty_bound_with(self, candidate: Abstraction) -> np.ndarray:
        """Eq. (bounds) of the set with ``candidate`` added (nothing is changed)."""
        lower, upper = observe(self._lower, self._upper, self._cs.exact)
        tighten(lower, upper, candidate)
        seen = ~np.isnan(self._cs.exact)
        lower[seen] = upper[seen] = np.clip(self._cs.exact[seen], 0.0, 1.0)
        return bound_from_interval(lower, upper)

    def _base(self) -> _Table:
        if self._table is None:
            self._table = _concat(self._parts) if self._parts else _table([])
        return self._table

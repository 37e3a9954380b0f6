"""The decoder's projection problem through Clarabel (the adapter :mod:`common.decoding.solver`).

:func:`solve_ball_projection` / :func:`solve_ball_projection_lazily` solve a
:class:`common.decoding.projection.BallProjection` (one component of Eq. (decod_paper) over the
sets of Eq. (constraints_abstraction)) with :func:`common.decoding.solver.solve_conic`, one unknown
per class of interchangeable variables (:func:`symmetry_classes`). The problem, its
certificate and the other methods live in :mod:`common.decoding.projection` and
:mod:`common.decoding.newton`. Units: map values in [0, 1], radii in value units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from common.decoding.projection import BallProjection, Multipliers
from common.decoding.solver import ConicSolution, SolverStatus, solve_conic


def csc_from_entries(
    rows: np.ndarray, cols: np.ndarray, data: np.ndarray, shape: tuple[int, int]
) -> sp.csc_matrix:
    """CSC from distinct ``(row, col)`` entries, rows sorted within each column (the form
    scipy's COO conversion gives), without the COO detour."""
    order = np.lexsort((rows, cols))
    indptr = np.zeros(shape[1] + 1, dtype=np.int64)
    np.cumsum(np.bincount(cols, minlength=shape[1]), out=indptr[1:])
    return sp.csc_matrix((data[order], rows[order], indptr), shape=shape)


def symmetry_classes(p: BallProjection) -> tuple[np.ndarray, np.ndarray]:
    """Classes of interchangeable variables of Eq. (decod_paper)'s projection: the same
    column of ``G``, the same cones (with multiplicity), the same ``lo``, ``hi`` and ``c``.
    Returns each variable's class and each class's size.

    Swapping two variables of a class maps the problem onto itself (the cone norms are
    symmetric in their entries), and the solution is unique (the objective is strictly
    convex), so they are equal at the optimum: solving for one value per class is exact.
    """
    n = p.n
    Gc = sp.csc_matrix(p.G)
    Gc.sort_indices()
    ind, dat, ptr = Gc.indices, Gc.data, Gc.indptr
    live = np.flatnonzero(p.var >= 0)
    o = np.lexsort((p.cone[live], p.var[live]))
    ev, ec = p.var[live][o], p.cone[live][o]
    cptr = np.searchsorted(ev, np.arange(n + 1))
    box = np.stack([p.lo, p.hi, p.c], axis=1)
    # one row of 64-bit words per variable: its G column (rows, then values), its cones
    # and its (lo, hi, c), each run padded with zeros behind its length; equal rows are
    # equal (rows, values, cones, box) bytes, floats compared by their bits
    g_n, c_n = np.diff(ptr), np.diff(cptr)
    kg, kc = int(g_n.max(initial=0)), int(c_n.max(initial=0))
    key = np.zeros((n, 2 + 2 * kg + kc + 3), dtype=np.uint64)
    key[:, 0], key[:, 1] = g_n, c_n
    col = np.repeat(np.arange(n), g_n)
    slot = np.arange(col.size) - ptr[col]
    key[col, 2 + slot] = ind
    key[col, 2 + kg + slot] = np.ascontiguousarray(dat, dtype=np.float64).view(np.uint64)
    key[ev, 2 + 2 * kg + np.arange(ev.size) - cptr[ev]] = ec
    key[:, 2 + 2 * kg + kc :] = np.ascontiguousarray(box, dtype=np.float64).view(np.uint64)
    raw, width = key.tobytes(), key.shape[1] * 8
    seen: dict[bytes, int] = {}
    cls = np.array([seen.setdefault(raw[a : a + width], len(seen))
                    for a in range(0, n * width, width)], dtype=np.int64)
    return cls, np.bincount(cls, minlength=len(seen))


@dataclass(frozen=True, eq=False)
class _LinearRows:
    """The zero and non-negative rows of the conic form, in this order: the equalities
    ``G_eq z = u``, then ``G_in z <= u``, ``-G_in z <= -l`` and the box rows ``z_k <= hi``,
    ``-z_k <= -lo`` that are needed (``need_hi``, ``need_lo``: their classes). ``rows``,
    ``cols``, ``data``: the entries of ``A``; ``b``: the right-hand side."""

    rows: list[np.ndarray]
    cols: list[np.ndarray]
    data: list[np.ndarray]
    b: np.ndarray
    eq: np.ndarray  # (rows of G,) bool: an equality row
    n_eq: int
    n_ine: int
    need_hi: np.ndarray
    need_lo: np.ndarray

    @property
    def n_nonneg(self) -> int:
        return 2 * self.n_ine + self.need_hi.size + self.need_lo.size

    def row_multipliers(self, z: np.ndarray) -> np.ndarray:
        """``y`` of :class:`common.decoding.projection.Multipliers`, one per row of ``G``,
        from Clarabel's duals ``z`` (upper minus lower side for an interval row)."""
        n_eq, n_ine = self.n_eq, self.n_ine
        y = np.empty(self.eq.size)
        y[self.eq] = z[:n_eq]
        y[~self.eq] = z[n_eq : n_eq + n_ine] - z[n_eq + n_ine : n_eq + 2 * n_ine]
        return y

    def box_multipliers(self, z: np.ndarray, K: int) -> np.ndarray:
        """The box rows' duals per class (upper minus lower; 0 where no row is needed)."""
        base = self.n_eq + 2 * self.n_ine
        nh, nb = self.need_hi.size, self.need_hi.size + self.need_lo.size
        ybk = np.zeros(K)
        ybk[self.need_hi] += z[base : base + nh]
        ybk[self.need_lo] -= z[base + nh : base + nb]
        return ybk


@dataclass(frozen=True, eq=False)
class _ConeRows:
    """The second-order cones ``(t, y)`` of the conic form, one per cone of the problem:
    ``t = r_g``, ``y_e = wt_e (raw_e - centre_g)`` over the merged entries (``erow``: the
    row of each; ``entry``: the merged entry of each original one; ``wt``: ``sqrt`` of
    its count). ``rows``, ``cols``, ``data``, ``b``: as in :class:`_LinearRows`."""

    rows: list[np.ndarray]
    cols: list[np.ndarray]
    data: list[np.ndarray]
    b: np.ndarray
    sizes: list[int]
    erow: np.ndarray
    entry: np.ndarray
    wt: np.ndarray

    def multipliers(self, z: np.ndarray) -> np.ndarray:
        """``lam`` of :class:`common.decoding.projection.Multipliers`, per original entry
        (a class's share of its merged entry)."""
        return -z[self.erow][self.entry] / self.wt[self.entry]


def _merged_g(p: BallProjection, cls: np.ndarray, K: int) -> tuple[np.ndarray, ...]:
    """``G``'s columns summed per class, in ``G``'s stored order (as a sparse product
    would): the merged rows' nonzero entries ``(g_row, g_col, g_val)``."""
    Gr = p.G.tocsr()
    entry_row = np.repeat(np.arange(Gr.shape[0]), np.diff(Gr.indptr))
    keys, at = np.unique(entry_row * K + cls[Gr.indices], return_inverse=True)
    sums = np.bincount(at.ravel(), weights=Gr.data, minlength=keys.size)
    nz = sums != 0
    return keys[nz] // K, keys[nz] % K, sums[nz]


def _needed_box(p: BallProjection, cls: np.ndarray, K: int) -> tuple[np.ndarray, np.ndarray]:
    """The classes whose upper and lower box rows the rows and cones do not already imply
    (``implied_hi`` / ``implied_lo``, margin 1e-6 value units)."""
    need_hi = np.ones(K, dtype=bool)
    need_lo = np.ones(K, dtype=bool)
    if p.implied_hi is not None:
        need_hi = np.bincount(cls, weights=p.implied_hi > p.hi - 1e-6, minlength=K) > 0
    if p.implied_lo is not None:
        need_lo = np.bincount(cls, weights=p.implied_lo < p.lo + 1e-6, minlength=K) > 0
    return np.flatnonzero(need_hi), np.flatnonzero(need_lo)


def _linear_rows(p: BallProjection, cls: np.ndarray, rep: np.ndarray) -> _LinearRows:
    """The mean rows of Eq. (constraints_abstraction) and the box ``lo <= x <= hi`` on the
    class unknowns (``rep``: the first variable of each class)."""
    K = rep.size
    g_row, g_col, g_val = _merged_g(p, cls, K)
    eq = p.l == p.u
    ine = np.flatnonzero(~eq)
    n_eq = int(eq.sum())
    pos = np.empty(p.l.size, dtype=np.int64)
    pos[eq] = np.arange(n_eq)
    pos[ine] = n_eq + np.arange(ine.size)
    low = ~eq[g_row]
    lo, hi = p.lo[rep], p.hi[rep]
    need_hi, need_lo = _needed_box(p, cls, K)
    base = n_eq + 2 * ine.size
    rows = [
        pos[g_row],
        ine.size + pos[g_row[low]],
        base + np.arange(need_hi.size),
        base + need_hi.size + np.arange(need_lo.size),
    ]
    cols = [g_col, g_col[low], need_hi, need_lo]
    data = [g_val, -g_val[low], np.ones(need_hi.size), -np.ones(need_lo.size)]
    b = np.concatenate([p.u[eq], p.u[ine], -p.l[ine], hi[need_hi], -lo[need_lo]])
    return _LinearRows(rows, cols, data, b, eq, n_eq, int(ine.size), need_hi, need_lo)


def _merged_cone_entries(p: BallProjection, cls: np.ndarray) -> tuple[np.ndarray, ...]:
    """A class's entries in one cone become one entry of weight ``sqrt(count)``; constants
    stay one entry each. Returns each merged entry's cone, unknown (the class; negative
    for a constant), constant value and weight, and the merged entry of every original
    one."""
    free_e = p.var >= 0
    unit = np.where(free_e, cls[np.maximum(p.var, 0)], -1 - np.arange(p.cone.size))
    keys, entry = np.unique(np.stack([p.cone, unit], axis=1), axis=0, return_inverse=True)
    entry = entry.ravel()
    count = np.bincount(entry, minlength=keys.shape[0]).astype(float)
    val = np.zeros(keys.shape[0])
    val[entry[~free_e]] = p.val[~free_e]
    return keys[:, 0], keys[:, 1], val, np.sqrt(count), entry


def _cone_rows(p: BallProjection, cls: np.ndarray, K: int, first_row: int) -> _ConeRows:
    """The variance balls ``||raw_g - m_g 1|| <= r_g`` as second-order cones from row
    ``first_row`` on, with a free centre ``m_g`` (column ``K + j`` for the ``j``-th centred
    cone) per centred cone (radii in value units)."""
    C = p.radius.size
    centred = np.isnan(p.centre)
    mcol = K + np.cumsum(centred) - 1
    cone, evar, val, wt, entry = _merged_cone_entries(p, cls)
    free = evar >= 0
    # second-order cones (t, y): t = r_g, y_e = wt_e (raw_e - centre_g); entries by cone
    cnt = np.bincount(cone, minlength=C)
    start = first_row + np.cumsum(cnt + 1) - (cnt + 1)
    erow = start[cone] + 1 + np.arange(cone.size) - (np.cumsum(cnt) - cnt)[cone]
    cc = centred[cone]
    b = np.zeros(int(C + cnt.sum()))
    b[start - first_row] = p.radius
    b[erow - first_row] = wt * (np.where(free, 0.0, val) - np.where(cc, 0.0, p.centre[cone]))
    return _ConeRows(
        rows=[erow[free], erow[cc]],
        cols=[evar[free], mcol[cone[cc]]],
        data=[-wt[free], wt[cc]],
        b=b,
        sizes=(cnt + 1).tolist(),
        erow=erow,
        entry=entry,
        wt=wt,
    )


def solve_ball_projection(
    p: BallProjection,
    settings: dict[str, object] | None = None,
    *,
    merge: bool = True,
) -> tuple[ConicSolution, Multipliers]:
    """The BallProjection through Clarabel (cones as ``||raw_g - m_g 1|| <= r_g``, with a
    free centre ``m_g`` per centred cone; the objective as ``1/2 x^T x - c^T x``): one
    component of Eq. (decod_paper) over the sets of Eq. (constraints_abstraction). Units:
    map values in [0, 1], radii in value units.

    ``merge`` (default): one unknown ``z_k`` per :func:`symmetry_classes` class of ``w_k``
    variables, so the objective becomes ``1/2 sum_k w_k z_k^2 - w_k c_k z_k``, a row's
    coefficient the sum over the class, and a class's ``w`` entries in a cone one entry
    ``sqrt(w) (z_k - m_g)`` (the same norm); the problem is the same, only smaller.
    Returns the solution (``x`` cut to the n variables) and its multipliers in the
    convention of :func:`common.decoding.projection.kkt_residuals`.
    """
    n = p.n
    cls, w = symmetry_classes(p) if merge else (np.arange(n), np.ones(n, dtype=np.int64))
    K = int(w.size)
    rep = np.zeros(K, dtype=np.int64)
    rep[cls[::-1]] = np.arange(n)[::-1]  # the first variable of each class
    nq = int(np.isnan(p.centre).sum())
    lin = _linear_rows(p, cls, rep)
    soc = _cone_rows(p, cls, K, lin.b.size)
    b = np.concatenate([lin.b, soc.b])
    A = csc_from_entries(np.concatenate(lin.rows + soc.rows), np.concatenate(lin.cols + soc.cols),
                         np.concatenate(lin.data + soc.data), (b.size, K + nq))
    P = sp.csc_matrix((w.astype(float), np.arange(K), np.r_[np.arange(K + 1), np.full(nq, K)]),
                      shape=(K + nq, K + nq))  # diag(w, 0): no entries for the centres
    sol = solve_conic(
        P,
        np.r_[-w * p.c[rep], np.zeros(nq)],
        A,
        b,
        n_zero=lin.n_eq,
        n_nonneg=lin.n_nonneg,
        soc_sizes=soc.sizes,
        settings=settings,
    )
    z = sol.z
    mult = Multipliers(lin.row_multipliers(z), lin.box_multipliers(z, K)[cls] / w[cls],
                       soc.multipliers(z))
    x = sol.x[:K][cls] if sol.x.size else np.full(n, np.nan)
    return ConicSolution(x, sol.status, sol.iterations, sol.solve_time, z), mult


def solve_ball_projection_lazily(
    p: BallProjection,
    keep: np.ndarray,
    *,
    tol: float = 1e-9,
    max_rounds: int = 8,
    settings: dict[str, object] | None = None,
) -> tuple[ConicSolution, Multipliers]:
    """Clarabel with cone generation: solve with the cones ``keep`` only, add the cones the
    answer violates by more than ``tol`` (value units), repeat; Eq. (decod_paper) as in
    :func:`solve_ball_projection`. The answer of the last round meets every
    cone, so it solves the whole problem (the dropped cones get zero multipliers).

    Interchangeable variables are merged (:func:`solve_ball_projection`) when some row is
    a slab (quantised data). With equalities only there is no strictly feasible point,
    and merging moved Clarabel's answer by up to 2e-6 (measured), so those are solved
    as they are."""
    keep = np.asarray(keep, dtype=bool).copy()
    merge = bool(np.any(p.l < p.u))
    for _ in range(max_rounds):
        ek = keep[p.cone]
        sub = BallProjection(
            p.c,
            p.lo,
            p.hi,
            p.G,
            p.l,
            p.u,
            (np.cumsum(keep) - 1)[p.cone[ek]],
            p.var[ek],
            p.val[ek],
            p.centre[keep],
            p.radius[keep],
            p.implied_lo,
            p.implied_hi,
        )
        sol, m = solve_ball_projection(sub, settings, merge=merge)
        lam = np.zeros(p.cone.size)
        lam[ek] = m.lam
        v = p.cone_vectors(np.nan_to_num(sol.x, nan=0.5))
        nv = np.sqrt(np.bincount(p.cone, weights=v * v, minlength=p.radius.size))
        more = ~keep & (nv > p.radius + tol)
        if not more.any() or sol.status not in (SolverStatus.OPTIMAL, SolverStatus.ALMOST_OPTIMAL):
            break
        keep |= more
    return sol, Multipliers(m.y, m.yb, lam)

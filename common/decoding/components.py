"""The QP left after the decoder's deductions, split into connected components
(steps 3-4 of :mod:`common.decoding.decoder`).

:func:`assemble` builds one :class:`common.decoding.projection.BallProjection` over the free cells
(mean rows ``o_i - tol <= A_i x <= o_i + tol`` of the compressed cells with two or more
free cells, box bounds from those with one, a variance cone per compressed cell of size
> 1) and labels every variable, row and cone with its component (compressed cells sharing
free cells). :func:`subset` cuts out components, :func:`component_keys` gives each a
content key (same key, same QP, same solution) and :func:`bad_components` applies the
KKT certificate per component.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from common.decoding.deduce import INFEAS_TOL, Table
from common.decoding.projection import BallProjection, Multipliers, kkt_residuals

CERT_TOL = 1e-9  # feasibility / multiplier-sign tolerance of the certificates


# -- steps 3-5: the QP left after the deductions -----------------------------------


@dataclass(frozen=True, eq=False)
class Problem:
    """The QP left after the deductions, with the component of every row, cell and cone."""

    bp: BallProjection
    vcell: np.ndarray  # (n,) flat map index of each variable
    vcomp: np.ndarray
    rcomp: np.ndarray
    ccomp: np.ndarray
    n_comp: int
    cgid: np.ndarray  # (C,) table row (compressed cell) of each cone


@dataclass(frozen=True, eq=False)
class _Entries:
    """The table's entries (one per member of a compressed cell) seen from the free cells,
    the cells the deductions left unfixed: their variables are numbered in cell order."""

    gid: np.ndarray  # table row (compressed cell) of each entry
    free: np.ndarray  # the entry's cell is free
    var: np.ndarray  # the entry's variable (-1 for a fixed cell)
    n_var: int
    nfree: np.ndarray  # (G,) free members of each compressed cell (float counts)

    @classmethod
    def of(cls, tab: Table, cl: np.ndarray, val: np.ndarray) -> _Entries:
        fv = np.isnan(val)
        nv = int(fv.sum())
        vidx = np.full(val.size, -1)
        vidx[fv] = np.arange(nv)
        free_e = fv[cl]
        nfree = np.bincount(tab.gid, weights=free_e, minlength=tab.n_groups)
        return cls(tab.gid, free_e, vidx[cl], nv, nfree)


def assemble(
    tab: Table, cl: np.ndarray, val: np.ndarray, ids: np.ndarray, messages: list[str]
) -> Problem:
    """Mean rows ``o_i - tol <= A_i x <= o_i + tol`` for compressed cells with two or more
    free cells, box bounds from those with one, a cone per compressed cell of size > 1
    (Eq. (constraints_abstraction) on the free cells; map values in [0, 1])."""
    G = tab.n_groups
    en = _Entries.of(tab, cl, val)
    gid = en.gid
    sfix = np.bincount(gid, weights=np.where(en.free, 0.0, val[cl]), minlength=G)
    rem = en.nfree > 0
    lo_g = tab.mean - tab.mean_tol - sfix / tab.size
    hi_g = tab.mean + tab.mean_tol - sfix / tab.size
    free_cells = ids[np.isnan(val)]
    lo, hi = _one_free_box(tab, en, rem, lo_g, hi_g, free_cells, messages)
    rows = np.flatnonzero(rem & (en.nfree >= 2))
    Gm, rrow = _mean_rows(tab, en, rows)
    cones = np.flatnonzero(rem & ~np.isnan(tab.var) & (tab.size > 1))
    ec = _member(cones, G)[gid]
    radius = np.sqrt(tab.size * (tab.var + tab.var_tol))
    bp = BallProjection(
        c=np.full(en.n_var, 0.5),
        lo=lo,
        hi=hi,
        G=Gm,
        l=lo_g[rows],
        u=hi_g[rows],
        cone=_renumber(cones, G)[gid[ec]],
        var=en.var[ec],
        val=np.where(en.free[ec], 0.0, val[cl[ec]]),
        centre=np.where(tab.mean_tol == 0.0, tab.mean, np.nan)[cones],
        radius=radius[cones],
        **_implied_box(tab, gid[ec], en.var[ec], en.nfree, radius, en.n_var),
    )
    vcomp, rcomp, ccomp, n_comp = _components(en, rem, rows, rrow, bp)
    return Problem(bp, free_cells, vcomp, rcomp, ccomp, n_comp, cones)


def _one_free_box(
    tab: Table,
    en: _Entries,
    rem: np.ndarray,
    lo_g: np.ndarray,
    hi_g: np.ndarray,
    free_cells: np.ndarray,
    messages: list[str],
) -> tuple[np.ndarray, np.ndarray]:
    """The box ``lo <= x <= hi`` of the free cells: ``[0, 1]``, narrowed by the mean row of
    every quantised compressed cell with one free member left (``N_i lo_g <= x_j <= N_i
    hi_g``, ``lo_g``, ``hi_g`` the row's bounds less the fixed members' share). An empty
    interval beyond ``INFEAS_TOL`` is named in ``messages``; the bounds come back ordered."""
    gid = en.gid
    lo, hi = np.zeros(en.n_var), np.ones(en.n_var)
    e = en.free & (rem & (en.nfree == 1) & (tab.mean_tol > 0))[gid]
    np.maximum.at(lo, en.var[e], tab.size[gid[e]] * lo_g[gid[e]])
    np.minimum.at(hi, en.var[e], tab.size[gid[e]] * hi_g[gid[e]])
    if np.any(lo - hi > INFEAS_TOL):
        j = int(np.argmax(lo - hi))
        messages.append(
            f"cell {int(free_cells[j])}: the means bound it to the empty interval "
            f"[{lo[j]:.6g}, {hi[j]:.6g}]"
        )
    return np.minimum(lo, hi), np.maximum(lo, hi)


def _mean_rows(tab: Table, en: _Entries, rows: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
    """``A_i x`` of the compressed cells ``rows`` on the free cells (coefficients ``1/N_i``),
    and the row of each of their free entries."""
    G = tab.n_groups
    e = en.free & _member(rows, G)[en.gid]
    rrow = _renumber(rows, G)[en.gid[e]]
    Gm = sp.csr_matrix((1.0 / tab.size[en.gid[e]], (rrow, en.var[e])), shape=(rows.size, en.n_var))
    return Gm, rrow


def _components(
    en: _Entries, rem: np.ndarray, rows: np.ndarray, rrow: np.ndarray, bp: BallProjection
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """The component of every variable, mean row and cone: the connected components of
    the bipartite graph of the variables and the compressed cells left (``rem``)."""
    G, nv, gid = rem.size, en.n_var, en.gid
    remg = np.flatnonzero(rem)
    e = en.free & rem[gid]
    a, b = en.var[e], nv + _renumber(remg, G)[gid[e]]
    n_nodes = nv + remg.size
    graph = sp.csr_matrix((np.ones(a.size), (a, b)), shape=(n_nodes, n_nodes))
    n_comp, label = connected_components(graph, directed=False)
    vcomp = label[:nv]
    rcomp = np.zeros(rows.size, dtype=np.int64)
    rcomp[rrow] = vcomp[en.var[e & _member(rows, G)[gid]]]
    ccomp = np.zeros(bp.radius.size, dtype=np.int64)
    live = bp.var >= 0
    ccomp[bp.cone[live]] = vcomp[bp.var[live]]
    return vcomp, rcomp, ccomp, int(n_comp)


def _implied_box(
    tab: Table, g: np.ndarray, var: np.ndarray, nfree: np.ndarray, radius: np.ndarray, nv: int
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


def subset(p: Problem, keep: np.ndarray) -> Problem:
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
    return Problem(bp, p.vcell[vk], p.vcomp[vk], p.rcomp[rk], p.ccomp[ck], p.n_comp, p.cgid[ck])


def bad_components(p: Problem, x: np.ndarray, m: Multipliers) -> np.ndarray:
    """Components whose KKT residuals exceed CERT_TOL (the certificate fails)."""
    row, box, cone = kkt_residuals(p.bp, x, m)
    bad = (
        np.bincount(p.rcomp, weights=row > CERT_TOL, minlength=p.n_comp)
        + np.bincount(p.vcomp, weights=box > CERT_TOL, minlength=p.n_comp)
        + np.bincount(p.ccomp, weights=cone > CERT_TOL, minlength=p.n_comp)
    )
    return bad > 0


def component_keys(p: Problem) -> list[bytes]:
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
    width = np.bincount(comp, minlength=n_comp) * (8 * len(arrays))
    ends = np.cumsum(width)
    raw = stacked.tobytes()  # row-major: each component's rows are one run of bytes
    return [raw[a:b] for a, b in zip((ends - width).tolist(), ends.tolist(), strict=True)]

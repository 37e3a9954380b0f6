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


def assemble(
    tab: Table, cl: np.ndarray, val: np.ndarray, ids: np.ndarray, messages: list[str]
) -> Problem:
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
    return Problem(bp, ids[fv], vcomp, rcomp, ccomp, int(n_comp), cones)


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

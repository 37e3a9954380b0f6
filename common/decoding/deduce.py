"""The decoder's input table and its exact deductions (steps 1-2 of
:func:`common.decoding.decoder.decode`).

The compressed cells of many abstractions are concatenated into one :class:`Table`
(one row per compressed cell ``i``: members, ``N_i``, ``o_i``, ``V_i``, tolerances, and
which abstraction it came from), validated (:class:`DecodeError` for NaN or negative
data) and freed of exact duplicates (:func:`drop_duplicates`: a quantised compressed cell
sent twice with the same members and the same values is one constraint). The deductions
fix what the data pin: an exact group with ``V_i <= ZERO_VARIANCE`` is constant ``o_i``;
an exact group with one free cell left fixes it; contradictions beyond ``INFEAS_TOL``
become messages. Map values in [0, 1], variances in value units squared.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.constraints import Abstraction
from common.errors import TdeError

ZERO_VARIANCE = 1e-16  # exact V_i at or below this pins the group (moves x by <= sqrt(N V))
INFEAS_TOL = 1e-7  # a deduced contradiction larger than this is reported as infeasible


class DecodeError(TdeError, ValueError):
    """Decoder input that is malformed (not merely infeasible): NaN or negative data."""


@dataclass(frozen=True, eq=False)
class Table:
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


def table(abstractions: list[Abstraction], first: int = 0) -> Table:
    """The compressed cells of ``abstractions`` (numbered from ``first``), validated."""
    if not abstractions:
        z, zi = np.zeros(0), np.zeros(0, dtype=np.int64)
        return Table(zi, zi, z, z, z, z, z, zi, zi)
    k = np.array([ab.k for ab in abstractions])
    offsets = np.cumsum(k) - k
    tab = Table(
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


def one_table(ab: Abstraction, index: int) -> Table:
    return table([ab], index)


def _check(tab: Table, abstractions: list[Abstraction], first: int) -> None:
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


def concat(parts: list[Table]) -> Table:
    offsets = np.cumsum([0] + [p.n_groups for p in parts[:-1]])
    gid = np.concatenate([p.gid + o for p, o in zip(parts, offsets, strict=True)])
    cat = {
        f: np.concatenate([getattr(p, f) for p in parts])
        for f in ("cells", "size", "mean", "var", "mean_tol", "var_tol", "src", "sub")
    }
    return Table(gid=gid, **cat)


# -- step 2: exact deductions -----------------------------------------------------


def name(tab: Table, g: int) -> str:
    return f"abstraction #{int(tab.src[g])} compressed cell {int(tab.sub[g])}"


def _assign(
    val: np.ndarray,
    cells: np.ndarray,
    values: np.ndarray,
    groups: np.ndarray,
    tab: Table,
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
            f"{hi[b]:.6g} ({name(tab, int(groups[start[b]]))})"
        )
    val[uc] = np.where(np.isnan(old), values[start], old)


def deduce(
    tab: Table, cl: np.ndarray, val: np.ndarray, ids: np.ndarray, messages: list[str]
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


def verify_fixed(tab: Table, cl: np.ndarray, val: np.ndarray, messages: list[str]) -> None:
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
            f"{name(tab, int(g))}: mean {tab.mean[g]:.6g} contradicts the fixed "
            f"cells (mean {mean_x[g]:.6g})"
        )
    for g in np.flatnonzero(bad_var)[:3]:
        messages.append(
            f"{name(tab, int(g))}: variance {tab.var[g]:.6g} is below the spread "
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


def drop_duplicates(tab: Table) -> Table:
    """``tab`` with every duplicate of a quantised compressed cell emptied (same members,
    same ``o_i``, ``V_i`` and tolerances: the same constraint twice, e.g. a Sensor that
    stayed put and sent the same template again). The first copy is kept; the emptied rows
    stay in the table without members, so row numbers do not change. Exact-mode rows are
    left alone: their components have no strictly feasible point, and dropping a copy
    moved Clarabel's answer by ~1e-6 (within its accuracy there, but off the gate)."""
    G = tab.n_groups
    cnt = np.bincount(tab.gid, minlength=G)
    live = np.flatnonzero((cnt > 0) & ((tab.mean_tol > 0) | (tab.var_tol > 0)))
    if live.size < 2:
        return tab
    order = np.lexsort((tab.cells, tab.gid))  # members sorted: the same sums for any order
    sorted_cells, sgid = tab.cells[order], tab.gid[order]
    cf = sorted_cells.astype(np.float64)
    sums = [np.bincount(sgid, weights=w, minlength=G) for w in (cf, cf * cf, np.sqrt(cf + 1))]
    key = np.stack(
        [cnt, *sums, tab.mean, np.nan_to_num(tab.var, nan=-1.0), tab.mean_tol, tab.var_tol],
        axis=1,
    )[live]
    _, first, klass = np.unique(key, axis=0, return_index=True, return_inverse=True)
    if first.size == live.size:
        return tab
    rep = live[first[klass.ravel()]]
    start = np.cumsum(cnt) - cnt
    copy = live != rep
    g, r = live[copy], rep[copy]  # candidate copy and its first copy: same count (in key)
    n = cnt[g]
    within = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
    differ = sorted_cells[np.repeat(start[g], n) + within] != sorted_cells[
        np.repeat(start[r], n) + within]
    pair = np.repeat(np.arange(g.size), n)
    dup = g[np.bincount(pair, weights=differ, minlength=g.size) == 0]  # the same members
    if not dup.size:
        return tab
    drop = np.zeros(G, dtype=bool)
    drop[dup] = True
    keep = ~drop[tab.gid]
    return Table(tab.cells[keep], tab.gid[keep], tab.size, tab.mean, tab.var, tab.mean_tol,
                 tab.var_tol, tab.src, tab.sub)


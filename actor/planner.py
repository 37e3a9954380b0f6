"""The Actor's Path Planner: vertex costs, Eq. (cell_cost), and the optimal path, Eq. (path).

Dijkstra on the 4- or 8-connected grid of the estimate ``xhat`` (values in [0, 1]; costs in
traversal-time units). The graph, blocked cells, the observed-obstacle tier (a deviation
from the paper, ``docs/design.md``, "Planner") and the deterministic tie-breaking rule are
documented in :func:`plan_path`.
"""

from __future__ import annotations

import functools
import math
import operator
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order, dijkstra

from common.errors import TdeError
from common.grid import Cell, finite_grid

#: Relative tolerance under which two path costs count as a tie.
TIE_RTOL = 1e-9

#: Cost multiplier of an observed obstacle: ``OBSERVED_TIER * N^2 (eps + a)`` exceeds the
#: ``N * N (eps + a)`` bound on a simple path through unobserved cells by a factor 2.
OBSERVED_TIER = 2.0

#: Actor moves as (d_row, d_col) (UP = row - 1); also the backtracking neighbour order.
MOVES_4: tuple[Cell, ...] = ((-1, 0), (1, 0), (0, -1), (0, 1))
MOVES_8: tuple[Cell, ...] = (*MOVES_4, (-1, -1), (-1, 1), (1, -1), (1, 1))


class PlannerError(TdeError, ValueError):
    """Bad planner input (map, cell or parameter); the message names what is wrong."""


@dataclass(frozen=True)
class PlanResult:
    """Outcome of :func:`plan_path`.

    ``path`` runs from the start to the goal, both included, as ``(row, col)``
    cells, or is None when the goal is unreachable; ``cost`` is the sum of
    ``c_eps`` over ``path`` (``inf`` when unreachable).
    """

    path: tuple[Cell, ...] | None
    cost: float
    reachable: bool


def cell_cost(xhat: np.ndarray, *, a: float, eps: float) -> np.ndarray:
    """Eq. (cell_cost): ``c_eps(p) = xhat_p + a`` if ``xhat_p <= eps``, else ``N (eps + a)``.

    ``xhat`` is the ``(H, W)`` estimate (unitless, in [0, 1]); ``N = H * W`` is
    the number of map cells. Returns a new ``(H, W)`` float64 array of costs
    (traversal-time units). Raises :class:`PlannerError` on a malformed map,
    bad ``a``/``eps`` or a negative cost.
    """
    x = _check_map(xhat)
    _check_params(a, eps)
    n = x.size
    cost = np.where(x <= eps, x + a, n * (eps + a))
    if np.any(cost < 0):
        raise PlannerError(
            f"cell costs must be >= 0 (xhat + a < 0 at {int(np.sum(cost < 0))} cells); "
            f"xhat min {x.min():.4g}, a = {a}"
        )
    return cost


def path_cost(values: np.ndarray, path: Sequence[Cell], *, a: float, eps: float) -> float:
    """Sum of ``c_eps`` of Eq. (cell_cost) over the cells of ``path``, duplicates counted.

    ``values`` is the ``(H, W)`` map the costs are taken from (an estimate
    ``xhat`` or the true map ``x``); an empty path costs 0.
    """
    cost = cell_cost(values, a=a, eps=eps)
    cells = [_check_cell(c, cost.shape, f"path[{i}]") for i, c in enumerate(path)]
    return math.fsum(float(cost[r, c]) for r, c in cells)


def plan_path(
    xhat: np.ndarray,
    start: Cell,
    goal: Cell,
    *,
    a: float,
    eps: float,
    connectivity: int = 4,
    allow_blocked: bool = True,
    observed_blocked: np.ndarray | None = None,
) -> PlanResult:
    """Eq. (path): the path from ``start`` to ``goal`` minimising the sum of ``c_eps``.

    Graph: every cell of the ``(H, W)`` estimate ``xhat`` is a vertex; ``connectivity=4``
    gives the moves {UP, DOWN, LEFT, RIGHT}, ``8`` adds the diagonals. A diagonal move
    pays only the cost of the cell it enters (the paper's vertex-cost model), so it may
    pass between two diagonal obstacles. Dijkstra runs on directed edges weighted by the
    cost of the cell entered; the start's cost is added once, so the cost of a path is
    the sum of ``c_eps`` over all its cells, start and goal included (:func:`path_cost`).

    Blocked cells (``xhat > eps``) cost ``N (eps + a)``, so with ``allow_blocked=True``
    (the paper) every goal is reachable. With ``allow_blocked=False`` they leave the
    graph: every cell of the path, start and goal included, must lie in ``P_eps``, and an
    unreachable goal gives ``PlanResult(path=None, cost=inf, reachable=False)``.

    Observed obstacles (a deviation from the paper): ``observed_blocked``, a boolean
    ``(H, W)`` mask of cells observed exactly with ``x > eps``, raises those cells to
    ``OBSERVED_TIER * N^2 (eps + a)``, more than any simple path that avoids them: an
    observed obstacle is crossed only when no other route exists. With no mask the
    planner is the paper's. ``PlanResult.cost`` is always the Eq. (cell_cost) sum,
    without the tier.

    Ties (deterministic): costs equal to a relative ``TIE_RTOL`` are equal; among the
    optimal paths the one with the fewest cells, and among those the one found by
    walking back from the goal, always to the first admissible predecessor in the order
    above (``row - 1``), below, left (``col - 1``), right, then (8-connected only)
    up-left, up-right, down-left, down-right. On an open map from (0, 0) to (2, 2) this
    gives (0,0) (0,1) (0,2) (1,2) (2,2): along the row first, then down the column.

    Raises :class:`PlannerError` (a ``ValueError``) when ``start`` or ``goal`` is off
    the map, the mask does not match the map or ``connectivity`` is not 4 or 8.
    """
    paper_cost = cost = cell_cost(xhat, a=a, eps=eps)
    shape = cost.shape
    if observed_blocked is not None:
        cost = _tiered(cost, observed_blocked, a=a, eps=eps)
    s = _check_cell(start, shape, "start")
    g = _check_cell(goal, shape, "goal")
    moves = _moves(connectivity)
    allowed = np.ones(shape, dtype=bool) if allow_blocked else np.asarray(xhat) <= eps
    if not (allowed[s] and allowed[g]):
        return PlanResult(path=None, cost=math.inf, reachable=False)
    W = shape[1]
    src, dst = _all_edges(shape, moves) if allow_blocked else _edges(shape, moves, allowed)
    graph = _csr(src, dst, cost.reshape(-1)[dst], cost.size)
    dist = dijkstra(graph, directed=True, indices=s[0] * W + s[1])
    gi = g[0] * W + g[1]
    if not np.isfinite(dist[gi]):
        return PlanResult(path=None, cost=math.inf, reachable=False)
    path = _backtrack(dist, cost.reshape(-1), None if allow_blocked else allowed,
                      s[0] * W + s[1], gi, shape, moves)
    rows, cols = np.array(path).T
    # path_cost's sum (math.fsum is exact, so the order is free) of the cells just found
    total = math.fsum(paper_cost[rows, cols].tolist())
    return PlanResult(path=path, cost=total, reachable=True)


def _tiered(cost: np.ndarray, observed_blocked: np.ndarray, *, a: float, eps: float) -> np.ndarray:
    """``cost`` with the observed obstacles raised to ``OBSERVED_TIER * N^2 (eps + a)``."""
    mask = np.asarray(observed_blocked)
    if mask.shape != cost.shape or mask.dtype != bool:
        raise PlannerError(
            f"observed_blocked must be a boolean array of the map's shape {cost.shape}, "
            f"got {mask.dtype} {mask.shape}"
        )
    n = cost.size
    return np.where(mask, OBSERVED_TIER * n * n * (eps + a), cost)


# -- graph building -----------------------------------------------------------


def _edges(
    shape: tuple[int, int], moves: Sequence[Cell], allowed: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Directed edges (flat source, flat destination) between allowed cells, all moves,
    ordered by source, then destination (the order of a canonical CSR matrix)."""
    H, W = shape
    rows, cols = np.indices(shape)
    srcs, dsts = [], []
    for dr, dc in moves:
        r2, c2 = rows + dr, cols + dc
        ok = (r2 >= 0) & (r2 < H) & (c2 >= 0) & (c2 < W) & allowed
        ok[ok] &= allowed[r2[ok], c2[ok]]
        srcs.append((rows * W + cols)[ok])
        dsts.append((r2 * W + c2)[ok])
    src, dst = np.concatenate(srcs), np.concatenate(dsts)
    order = np.lexsort((dst, src))
    return src[order], dst[order]


@functools.lru_cache(maxsize=16)
def _all_edges(shape: tuple[int, int], moves: tuple[Cell, ...]) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_edges` between all cells (read-only; the graph of every ``allow_blocked`` plan)."""
    src, dst = _edges(shape, moves, np.ones(shape, dtype=bool))
    src.setflags(write=False)
    dst.setflags(write=False)
    return src, dst


def _csr(src: np.ndarray, dst: np.ndarray, weight: np.ndarray, n: int) -> sp.csr_matrix:
    """Sparse adjacency from edges in :func:`_edges` order, built directly in canonical CSR
    form (what the COO route gives); explicit zero weights stay edges (scipy's csgraph
    convention)."""
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(src, minlength=n), out=indptr[1:])
    return sp.csr_matrix((weight, dst, indptr), shape=(n, n))


def _backtrack(
    dist: np.ndarray,
    cost: np.ndarray,
    allowed: np.ndarray | None,
    si: int,
    gi: int,
    shape: tuple[int, int],
    moves: Sequence[Cell],
) -> tuple[Cell, ...]:
    """The fewest-cell optimal path, walked back from the goal in fixed predecessor order.

    An edge ``u -> v`` is *tight* when ``dist[u] + c(v) == dist[v]`` (to
    ``TIE_RTOL``); ``hops`` counts edges along tight edges from the start, so
    stepping back to a tight predecessor with one hop fewer always ends at the
    start, even when zero-cost cells (``a = 0``) make tight cycles. ``allowed``: the
    cells of the graph (None: all).
    """
    H, W = shape
    hops = _tight_hops(dist, cost, allowed, si, shape, moves)
    # the walk in Python floats (_is_tight_one), without numpy scalars
    path = [gi]
    v = gi
    while v != si:
        r, c = divmod(v, W)
        hv, cv, dv = hops.item(v) - 1, cost.item(v), dist.item(v)
        for dr, dc in moves:
            pr, pc = r + dr, c + dc  # neighbours in MOVES order
            if not (0 <= pr < H and 0 <= pc < W):
                continue
            u = pr * W + pc
            if hops.item(u) == hv and _is_tight_one(dist.item(u), cv, dv):
                break
        else:  # pragma: no cover - impossible: finite hops[v] means a tight predecessor exists
            raise AssertionError("planner backtracking lost the optimal path")
        path.append(u)
        v = u
    return tuple((int(j // W), int(j % W)) for j in reversed(path))


def _tight_hops(
    dist: np.ndarray,
    cost: np.ndarray,
    allowed: np.ndarray | None,
    si: int,
    shape: tuple[int, int],
    moves: Sequence[Cell],
) -> np.ndarray:
    """Edges from ``si`` to every cell along tight edges (inf where none leads).

    The tight edges of the grid graph (:func:`_edges` between ``allowed`` cells, or
    :func:`_all_edges`), found per move on shifted views of the map instead of per edge:
    the same test as :func:`_is_tight`, the same edge set, so the same hop counts.
    """
    H, W = shape
    d, c = dist.reshape(H, W), cost.reshape(H, W)
    finite = np.isfinite(d)
    order = sorted(moves, key=lambda m: m[0] * W + m[1])  # ascending destination per source
    masks = np.zeros((H, W, len(order)), dtype=bool)
    for j, (dr, dc) in enumerate(order):
        us = (slice(max(0, -dr), H - max(0, dr)), slice(max(0, -dc), W - max(0, dc)))
        vs = (slice(max(0, dr), H + min(0, dr)), slice(max(0, dc), W + min(0, dc)))
        dv = d[vs]
        with np.errstate(invalid="ignore"):
            gap = np.abs(d[us] + c[vs] - dv)
        tight = finite[us] & (gap <= TIE_RTOL * (1.0 + np.abs(dv)))
        if allowed is not None:
            tight &= allowed[us] & allowed[vs]
        masks[(*us, j)] = tight
    src, j = np.nonzero(masks.reshape(H * W, len(order)))
    offset = np.array([dr * W + dc for dr, dc in order], dtype=np.int64)
    graph = _csr(src, src + offset[j], np.ones(src.size), H * W)
    return _bfs_depth(graph, si)


def _bfs_depth(graph: sp.csr_matrix, root: int) -> np.ndarray:
    """Unweighted shortest-path lengths from ``root`` (float, inf where unreachable), what
    ``dijkstra(unweighted=True)`` gives, without its heap: the depths of the breadth-first
    tree. A first-in first-out search lists the cells level by level, each level the
    children of the one before, so the levels are runs of the order; the depths are
    checked against the tree (``depth[v] == depth[pred[v]] + 1``), and found by pointer
    jumping instead should that ever fail."""
    n = graph.shape[0]
    order, pred = breadth_first_order(graph, root, directed=True, return_predecessors=True)
    pos = np.empty(n, dtype=np.int64)
    pos[order] = np.arange(order.size)
    parent = pos[pred[order[1:]]]  # position of each listed cell's parent (root excluded)
    ends = [1]
    while ends[-1] < order.size:  # level L + 1: the cells whose parent lies in level L
        ends.append(1 + int(np.searchsorted(parent, ends[-1], side="left")))
        if ends[-1] <= ends[-2]:
            break  # not a level-ordered list: fall back below
    depth = np.zeros(n, dtype=np.int64)
    if ends[-1] == order.size:
        depth[order] = np.repeat(np.arange(len(ends)), np.diff([0, *ends]))
    if not np.array_equal(depth[order[1:]], depth[pred[order[1:]]] + 1):
        depth = _jump_depth(order, pred, n)
    out = np.full(n, np.inf)
    out[order] = depth[order]
    return out


def _jump_depth(order: np.ndarray, pred: np.ndarray, n: int) -> np.ndarray:
    """Depths of the tree ``pred`` (cells listed in ``order``, root first), by pointer
    jumping."""
    up = np.arange(n)
    up[order[1:]] = pred[order[1:]]  # the root and unlisted cells point at themselves
    depth = np.zeros(n, dtype=np.int64)
    depth[order[1:]] = 1
    while True:  # depth[v]: edges from v up to up[v]; jump until every up[v] is the root
        nxt = up[up]
        if np.array_equal(nxt, up):
            return depth
        depth += depth[up]
        up = nxt


def _is_tight(dist_u: np.ndarray, cost_v: np.ndarray, dist_v: np.ndarray) -> np.ndarray:
    """``dist_u + cost_v == dist_v`` to a relative ``TIE_RTOL`` (False where dist_u is inf)."""
    with np.errstate(invalid="ignore"):
        gap = np.abs(dist_u + cost_v - dist_v)
    return np.isfinite(dist_u) & (gap <= TIE_RTOL * (1.0 + np.abs(dist_v)))


def _is_tight_one(dist_u: float, cost_v: float, dist_v: float) -> bool:
    """:func:`_is_tight` for one edge in Python floats (the same IEEE arithmetic)."""
    return math.isfinite(dist_u) and abs(dist_u + cost_v - dist_v) <= TIE_RTOL * (
        1.0 + abs(dist_v))


# -- validation ---------------------------------------------------------------


def _moves(connectivity: int) -> tuple[Cell, ...]:
    if connectivity == 4:
        return MOVES_4
    if connectivity == 8:
        return MOVES_8
    raise PlannerError(f"connectivity must be 4 or 8, got {connectivity!r}")


def _check_map(xhat: np.ndarray) -> np.ndarray:
    return finite_grid(xhat, "xhat", PlannerError)


def _check_params(a: float, eps: float) -> None:
    if not (math.isfinite(a) and a >= 0):
        raise PlannerError(f"movement penalty a must be finite and >= 0, got {a!r}")
    if not math.isfinite(eps):
        raise PlannerError(f"obstacle threshold eps must be finite, got {eps!r}")


def _check_cell(cell: Cell, shape: tuple[int, int], name: str) -> Cell:
    try:
        r, c = (operator.index(v) for v in cell)
    except (TypeError, ValueError):
        raise PlannerError(f"{name} must be a (row, col) pair of integers, got {cell!r}") from None
    if not (0 <= r < shape[0] and 0 <= c < shape[1]):
        raise PlannerError(f"{name} {(r, c)} is off the {shape[0]}x{shape[1]} map")
    return r, c

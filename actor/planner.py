"""The Actor's Path Planner: vertex costs, Eq. (cell_cost), and the optimal path, Eq. (path).

Dijkstra on the 4- or 8-connected grid of the estimate ``xhat`` (values in [0, 1]; costs in
traversal-time units). The graph, blocked cells, the observed-obstacle tier (a deviation
from the paper, ``docs/design.md``, "Planner") and the deterministic tie-breaking rule are
documented in :func:`plan_path`; the graphs themselves are built by :mod:`actor.grid_graph`.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.sparse.csgraph import dijkstra

from actor.grid_graph import all_grid_edges, bfs_depth, csr_from_edges, grid_edges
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
    if observed_blocked is not None:
        cost = tiered_cost(cost, observed_blocked, a=a, eps=eps)
    s = _check_cell(start, cost.shape, "start")
    g = _check_cell(goal, cost.shape, "goal")
    moves = _moves(connectivity)
    path = _optimal_path(cost, s, g, moves, None if allow_blocked else np.asarray(xhat) <= eps)
    if path is None:
        return PlanResult(path=None, cost=math.inf, reachable=False)
    rows, cols = np.array(path).T
    # path_cost's sum (math.fsum is exact, so the order is free) of the cells just found
    total = math.fsum(paper_cost[rows, cols].tolist())
    return PlanResult(path=path, cost=total, reachable=True)


def _optimal_path(
    cost: np.ndarray, s: Cell, g: Cell, moves: tuple[Cell, ...], allowed: np.ndarray | None
) -> tuple[Cell, ...] | None:
    """Eq. (path) on the grid graph of ``moves`` between the ``allowed`` cells (None: all)
    with the vertex costs ``cost`` (traversal-time units): Dijkstra from ``s``, then the
    tie-broken walk back from ``g`` (:func:`_backtrack`); None when ``g`` is unreachable."""
    shape = cost.shape
    if allowed is not None and not (allowed[s] and allowed[g]):
        return None
    W = shape[1]
    if allowed is None:
        src, dst = all_grid_edges(shape, moves)
    else:
        src, dst = grid_edges(shape, moves, allowed)
    graph = csr_from_edges(src, dst, cost.reshape(-1)[dst], cost.size)
    dist = dijkstra(graph, directed=True, indices=s[0] * W + s[1])
    gi = g[0] * W + g[1]
    if not np.isfinite(dist[gi]):
        return None
    return _backtrack(dist, cost.reshape(-1), allowed, s[0] * W + s[1], gi, shape, moves)


def tiered_cost(
    cost: np.ndarray, observed_blocked: np.ndarray, *, a: float, eps: float
) -> np.ndarray:
    """``cost`` (the ``(H, W)`` costs of Eq. (cell_cost), traversal-time units) with the
    observed obstacles, the boolean mask ``observed_blocked``, raised to ``OBSERVED_TIER
    * N^2 (eps + a)`` (the tier of :func:`plan_path`). Raises :class:`PlannerError` when
    the mask is not boolean of the map's shape."""
    mask = np.asarray(observed_blocked)
    if mask.shape != cost.shape or mask.dtype != bool:
        raise PlannerError(
            f"observed_blocked must be a boolean array of the map's shape {cost.shape}, "
            f"got {mask.dtype} {mask.shape}"
        )
    n = cost.size
    return np.where(mask, OBSERVED_TIER * n * n * (eps + a), cost)


# -- the walk back along tight edges --------------------------------------------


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
    # the walk in Python floats (is_tight_one), without numpy scalars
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
            if hops.item(u) == hv and is_tight_one(dist.item(u), cv, dv):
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

    The tight edges of the grid graph (:func:`actor.grid_graph.grid_edges` between
    ``allowed`` cells, or :func:`actor.grid_graph.all_grid_edges`), found per move on
    shifted views of the map instead of per edge: the same test as :func:`is_tight`, the
    same edge set, so the same hop counts.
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
    graph = csr_from_edges(src, src + offset[j], np.ones(src.size), H * W)
    return bfs_depth(graph, si)


def is_tight(dist_u: np.ndarray, cost_v: np.ndarray, dist_v: np.ndarray) -> np.ndarray:
    """The tie test of :func:`plan_path` per edge ``u -> v``: ``dist_u + cost_v == dist_v``
    to a relative ``TIE_RTOL`` (False where ``dist_u`` is inf); path costs in
    traversal-time units."""
    with np.errstate(invalid="ignore"):
        gap = np.abs(dist_u + cost_v - dist_v)
    return np.isfinite(dist_u) & (gap <= TIE_RTOL * (1.0 + np.abs(dist_v)))


def is_tight_one(dist_u: float, cost_v: float, dist_v: float) -> bool:
    """:func:`is_tight` for one edge in Python floats (the same IEEE arithmetic)."""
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

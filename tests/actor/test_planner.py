"""Path Planner: Eq. (cell_cost) and Eq. (path), against hand-worked maps and a slow reference."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from actor.planner import PlannerError, PlanResult, cell_cost, path_cost, plan_path
from common.errors import TdeError

# 3 x 4 map with a two-cell obstacle in row 1 (values > eps = 0.5).
MAP_3x4 = np.array(
    [
        [0.4, 0.4, 0.4, 0.4],
        [0.0, 1.0, 1.0, 0.0],
        [0.1, 0.3, 0.1, 0.1],
    ]
)
A, EPS = 0.1, 0.5  # blocked cells cost N (eps + a) = 12 * 0.6 = 7.2


def moves(connectivity: int) -> set[tuple[int, int]]:
    four = {(-1, 0), (1, 0), (0, -1), (0, 1)}
    return four if connectivity == 4 else four | {(-1, -1), (-1, 1), (1, -1), (1, 1)}


def assert_valid_path(res: PlanResult, start, goal, shape, connectivity: int) -> None:
    assert res.reachable and res.path is not None
    assert res.path[0] == start and res.path[-1] == goal
    steps = {(b[0] - a[0], b[1] - a[1]) for a, b in zip(res.path, res.path[1:], strict=False)}
    assert steps <= moves(connectivity)
    assert all(0 <= r < shape[0] and 0 <= c < shape[1] for r, c in res.path)


# -- Eq. (cell_cost) ------------------------------------------------------------


def test_cell_cost_by_hand() -> None:
    x = np.array([[0.2, 0.6], [0.501, 1.0]])
    got = cell_cost(x, a=0.025, eps=0.501)
    # N = 4; free cells x + a; blocked cells 4 * (0.501 + 0.025) = 2.104; 0.501 <= eps is free.
    np.testing.assert_allclose(got, [[0.225, 2.104], [0.526, 2.104]], rtol=0, atol=1e-15)


def test_cell_cost_rejects_bad_input() -> None:
    with pytest.raises(PlannerError, match="finite"):
        cell_cost(np.array([[0.0, np.nan]]), a=0.1, eps=0.5)
    with pytest.raises(PlannerError, match=r"\(H, W\)"):
        cell_cost(np.zeros(4), a=0.1, eps=0.5)
    with pytest.raises(PlannerError, match="penalty a"):
        cell_cost(np.zeros((2, 2)), a=-0.1, eps=0.5)
    with pytest.raises(PlannerError, match=">= 0"):
        cell_cost(np.full((2, 2), -0.5), a=0.1, eps=0.5)


# -- Eq. (path): hand-worked maps ---------------------------------------------------


def test_3x4_obstacle_4_connected_by_hand() -> None:
    # Top detour: 0.1 + 4 * 0.5 + 0.1 = 2.2; through the wall: 0.1 + 2 * 7.2 + 0.1 = 14.6;
    # bottom detour: 0.1 + 0.2 + 0.4 + 0.2 + 0.2 + 0.1 = 1.2 (the optimum).
    res = plan_path(MAP_3x4, (1, 0), (1, 3), a=A, eps=EPS)
    assert res.path == ((1, 0), (2, 0), (2, 1), (2, 2), (2, 3), (1, 3))
    assert res.cost == pytest.approx(1.2, abs=1e-12)
    assert res.reachable
    same = plan_path(MAP_3x4, (1, 0), (1, 3), a=A, eps=EPS, allow_blocked=False)
    assert same == res


def test_3x4_obstacle_8_connected_by_hand() -> None:
    # Diagonals: (1,0) -> (2,1) -> (2,2) -> (1,3) costs 0.1 + 0.4 + 0.2 + 0.1 = 0.8;
    # over the top (1,0) -> (0,1) -> (0,2) -> (1,3) costs 0.1 + 0.5 + 0.5 + 0.1 = 1.2.
    res = plan_path(MAP_3x4, (1, 0), (1, 3), a=A, eps=EPS, connectivity=8)
    assert res.path == ((1, 0), (2, 1), (2, 2), (1, 3))
    assert res.cost == pytest.approx(0.8, abs=1e-12)


def test_wall_is_crossed_at_its_cheapest_point_only_when_blocked_cells_are_allowed() -> None:
    # Column 1 is a full wall; crossing it costs N (eps + a) = 6 * 0.6 = 3.6 per wall cell.
    x = np.array([[0.0, 0.9, 0.0], [0.0, 0.6, 0.0]])
    res = plan_path(x, (0, 0), (0, 2), a=A, eps=EPS)
    # Straight through one wall cell: 0.1 + 3.6 + 0.1 = 3.8 (any detour adds cells).
    assert res.path == ((0, 0), (0, 1), (0, 2))
    assert res.cost == pytest.approx(3.8, abs=1e-12)
    blocked = plan_path(x, (0, 0), (0, 2), a=A, eps=EPS, allow_blocked=False)
    assert blocked == PlanResult(path=None, cost=math.inf, reachable=False)


def test_blocked_start_or_goal_is_unreachable_without_blocked_cells() -> None:
    res = plan_path(MAP_3x4, (1, 1), (1, 3), a=A, eps=EPS, allow_blocked=False)
    assert not res.reachable and res.path is None and res.cost == math.inf
    res = plan_path(MAP_3x4, (1, 0), (1, 2), a=A, eps=EPS, allow_blocked=False)
    assert not res.reachable
    # ... but reachable in the paper's model: round the bottom, entering (1,2) from below
    # costs 0.1 + 0.2 + 0.4 + 0.2 + 7.2 = 8.1 (straight through the wall: 14.5).
    res = plan_path(MAP_3x4, (1, 0), (1, 2), a=A, eps=EPS)
    assert res.path == ((1, 0), (2, 0), (2, 1), (2, 2), (1, 2))
    assert res.cost == pytest.approx(8.1, abs=1e-12)


def test_start_equals_goal_costs_the_start_cell() -> None:
    res = plan_path(MAP_3x4, (2, 1), (2, 1), a=A, eps=EPS)
    assert res.path == ((2, 1),) and res.cost == pytest.approx(0.4)


def test_tie_rule_on_an_open_map() -> None:
    # Documented rule: walking back from the goal, take the neighbour above first, then left.
    x = np.zeros((3, 3))
    assert plan_path(x, (0, 0), (2, 2), a=A, eps=EPS).path == (
        (0, 0),
        (0, 1),
        (0, 2),
        (1, 2),
        (2, 2),
    )
    assert plan_path(x, (2, 2), (0, 0), a=A, eps=EPS).path == (
        (2, 2),
        (2, 1),
        (2, 0),
        (1, 0),
        (0, 0),
    )
    # Back from (0, 2): nothing above, so below first: (1, 2), (2, 2), then left twice.
    assert plan_path(x, (2, 0), (0, 2), a=A, eps=EPS).path == (
        (2, 0),
        (2, 1),
        (2, 2),
        (1, 2),
        (0, 2),
    )


def test_zero_cost_cells_give_the_fewest_cell_optimal_path() -> None:
    # a = 0 on a free map: every path costs 0; the planner still returns a shortest one.
    x = np.zeros((4, 5))
    res = plan_path(x, (0, 0), (0, 4), a=0.0, eps=EPS)
    assert res.cost == 0.0
    assert res.path == tuple((0, c) for c in range(5))
    res = plan_path(x, (3, 4), (0, 0), a=0.0, eps=EPS, connectivity=8)
    assert len(res.path) == 5  # Chebyshev distance 4, plus the start


def test_path_cost_counts_every_visit() -> None:
    path = [(1, 0), (2, 0), (1, 0), (1, 1)]
    assert path_cost(MAP_3x4, path, a=A, eps=EPS) == pytest.approx(0.1 + 0.2 + 0.1 + 7.2)
    assert path_cost(MAP_3x4, [], a=A, eps=EPS) == 0.0
    with pytest.raises(PlannerError, match=r"path\[1\]"):
        path_cost(MAP_3x4, [(0, 0), (3, 0)], a=A, eps=EPS)


@pytest.mark.parametrize(
    ("start", "goal", "word"),
    [((-1, 0), (1, 3), "start"), ((0, 0), (3, 0), "goal"), ((0, 4), (0, 0), "start")],
)
def test_off_map_cells_raise_a_value_error(start, goal, word) -> None:
    with pytest.raises(ValueError, match=f"{word} .* off the 3x4 map") as info:
        plan_path(MAP_3x4, start, goal, a=A, eps=EPS)
    assert isinstance(info.value, TdeError)


def test_bad_arguments_raise() -> None:
    with pytest.raises(PlannerError, match="connectivity"):
        plan_path(MAP_3x4, (0, 0), (1, 3), a=A, eps=EPS, connectivity=6)
    with pytest.raises(PlannerError, match="integers"):
        plan_path(MAP_3x4, (0.5, 0), (1, 3), a=A, eps=EPS)
    with pytest.raises(PlannerError, match="integers"):
        plan_path(MAP_3x4, (0, 0, 0), (1, 3), a=A, eps=EPS)


# -- against an independent slow formulation --------------------------------------


def bellman_ford(x: np.ndarray, start, goal, *, a, eps, connectivity, allow_blocked=True):
    """Slow reference: lexicographic (cost, cells) Bellman-Ford over vertex costs, pure Python.

    Works on exact dyadic costs, so ties are exact. Returns (cost, cells) or None.
    """
    H, W = x.shape
    n = H * W
    cost = {}
    for r in range(H):
        for c in range(W):
            if x[r, c] <= eps:
                cost[r, c] = float(x[r, c]) + a
            elif allow_blocked:
                cost[r, c] = n * (eps + a)
    if start not in cost or goal not in cost:
        return None
    best = {start: (cost[start], 1)}
    for _ in range(n):
        changed = False
        for (r, c), (d, k) in list(best.items()):
            for dr, dc in moves(connectivity):
                q = (r + dr, c + dc)
                if q in cost and (cand := (d + cost[q], k + 1)) < best.get(q, (math.inf, 0)):
                    best[q] = cand
                    changed = True
        if not changed:
            break
    return best.get(goal)


@pytest.mark.parametrize("seed", range(12))
@pytest.mark.parametrize("connectivity", [4, 8])
def test_matches_slow_bellman_ford_on_random_maps(seed: int, connectivity: int) -> None:
    rng = np.random.default_rng(seed)
    H, W = rng.integers(2, 8, size=2)
    # Dyadic values and a so that sums are exact and equal-cost ties are frequent.
    x = rng.choice([0.0, 0.25, 0.5, 1.0], size=(H, W), p=[0.4, 0.2, 0.2, 0.2])
    start = (int(rng.integers(H)), int(rng.integers(W)))
    goal = (int(rng.integers(H)), int(rng.integers(W)))
    for allow in (True, False):
        ref = bellman_ford(
            x, start, goal, a=0.25, eps=0.5, connectivity=connectivity, allow_blocked=allow
        )
        res = plan_path(
            x, start, goal, a=0.25, eps=0.5, connectivity=connectivity, allow_blocked=allow
        )
        if ref is None:
            assert res == PlanResult(path=None, cost=math.inf, reachable=False)
            continue
        assert_valid_path(res, start, goal, x.shape, connectivity)
        assert (res.cost, len(res.path)) == ref
        assert res.cost == path_cost(x, res.path, a=0.25, eps=0.5)
        if not allow:
            assert all(x[p] <= 0.5 for p in res.path)


@pytest.mark.parametrize("seed", range(6))
def test_matches_slow_reference_with_continuous_values(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    x = rng.random((6, 7))
    ref = bellman_ford(x, (0, 0), (5, 6), a=0.025, eps=0.501, connectivity=4)
    res = plan_path(x, (0, 0), (5, 6), a=0.025, eps=0.501)
    assert_valid_path(res, (0, 0), (5, 6), x.shape, 4)
    assert res.cost == pytest.approx(ref[0], rel=1e-12)


def test_256x256_is_fast() -> None:
    rng = np.random.default_rng(7)
    x = rng.random((256, 256))
    t0 = time.perf_counter()
    res = plan_path(x, (0, 0), (255, 255), a=0.025, eps=0.501)
    elapsed = time.perf_counter() - t0
    assert_valid_path(res, (0, 0), (255, 255), x.shape, 4)
    assert elapsed < 5.0, f"256x256 planning took {elapsed:.2f} s"


# -- observed obstacles (the documented deviation) ------------------------------------

# Column 1 decodes as blocked everywhere; only (0, 1) was seen by the Actor.
WALL = np.array([[0.0, 1.0, 0.0], [0.0, 0.75, 0.0], [0.0, 0.75, 0.0]])
SEEN = np.array([[False, True, False], [False, False, False], [False, False, False]])


def test_observed_obstacle_is_avoided_when_another_route_exists_by_hand() -> None:
    # N = 9, a = 0.125, eps = 0.5: a blocked cell costs 9 * 0.625 = 5.625.
    # Paper: straight through (0,1): 0.125 + 5.625 + 0.125 = 5.875.
    paper = plan_path(WALL, (0, 0), (0, 2), a=0.125, eps=0.5)
    assert paper.path == ((0, 0), (0, 1), (0, 2))
    assert paper.cost == 5.875
    # Observed tier: (0,1) costs 2 * 81 * 0.625 = 101.25, so the detour through the
    # unobserved (1,1) wins: 4 * 0.125 + 5.625 = 6.125, which is the reported cost.
    res = plan_path(WALL, (0, 0), (0, 2), a=0.125, eps=0.5, observed_blocked=SEEN)
    assert res.path == ((0, 0), (1, 0), (1, 1), (1, 2), (0, 2))
    assert res.cost == 6.125 == path_cost(WALL, res.path, a=0.125, eps=0.5)


def test_observed_obstacle_is_crossed_when_it_is_the_only_route() -> None:
    seen = np.ones((1, 3), dtype=bool)
    seen[0, 0] = seen[0, 2] = False
    x = np.array([[0.0, 1.0, 0.0]])
    res = plan_path(x, (0, 0), (0, 2), a=0.125, eps=0.5, observed_blocked=seen)
    assert res.reachable and res.path == ((0, 0), (0, 1), (0, 2))
    blocked = plan_path(x, (0, 0), (0, 2), a=0.125, eps=0.5, allow_blocked=False,
                        observed_blocked=seen)
    assert not blocked.reachable


def test_observed_mask_must_match_the_map() -> None:
    with pytest.raises(PlannerError, match="observed_blocked"):
        plan_path(WALL, (0, 0), (0, 2), a=0.125, eps=0.5, observed_blocked=SEEN[:2])
    with pytest.raises(PlannerError, match="observed_blocked"):
        plan_path(WALL, (0, 0), (0, 2), a=0.125, eps=0.5, observed_blocked=SEEN.astype(int))


def lexicographic_reference(x, seen, start, goal, *, a, eps, connectivity):
    """Slow reference: Bellman-Ford on (observed obstacles crossed, cost, cells) triples."""
    H, W = x.shape
    n = H * W
    cost = {(r, c): (float(x[r, c]) + a if x[r, c] <= eps else n * (eps + a))
            for r in range(H) for c in range(W)}
    best = {start: (int(seen[start]), cost[start], 1)}
    for _ in range(n):
        changed = False
        for (r, c), (o, d, k) in list(best.items()):
            for dr, dc in moves(connectivity):
                q = (r + dr, c + dc)
                if q in cost:
                    cand = (o + int(seen[q]), d + cost[q], k + 1)
                    if cand < best.get(q, (math.inf, math.inf, 0)):
                        best[q] = cand
                        changed = True
        if not changed:
            break
    return best[goal]


@pytest.mark.parametrize("seed", range(12))
@pytest.mark.parametrize("connectivity", [4, 8])
def test_observed_tier_is_lexicographic_on_random_maps(seed: int, connectivity: int) -> None:
    """Fewest observed obstacles first, then Eq. (cell_cost), then fewest cells."""
    rng = np.random.default_rng(500 + seed)
    H, W = rng.integers(2, 8, size=2)
    x = rng.choice([0.0, 0.25, 0.5, 1.0], size=(H, W), p=[0.3, 0.2, 0.2, 0.3])
    seen = (x > 0.5) & (rng.random((H, W)) < 0.6)
    start = (int(rng.integers(H)), int(rng.integers(W)))
    goal = (int(rng.integers(H)), int(rng.integers(W)))
    res = plan_path(x, start, goal, a=0.25, eps=0.5, connectivity=connectivity,
                    observed_blocked=seen)
    assert_valid_path(res, start, goal, x.shape, connectivity)
    crossed = sum(int(seen[p]) for p in res.path)
    ref = lexicographic_reference(x, seen, start, goal, a=0.25, eps=0.5,
                                  connectivity=connectivity)
    assert (crossed, res.cost, len(res.path)) == ref


@pytest.mark.parametrize("connectivity", [4, 8])
def test_graph_built_directly_equals_scipys_coo_route(connectivity):
    """The planner's CSR graph (edges in canonical order, built without COO) has the
    same arrays as scipy's COO conversion, with and without a mask of allowed cells."""
    import scipy.sparse as sp

    from actor.grid_graph import all_grid_edges, csr_from_edges, grid_edges
    from actor.planner import MOVES_4, MOVES_8

    rng = np.random.default_rng(3)
    shape = (7, 9)
    moves = MOVES_8 if connectivity == 8 else MOVES_4
    weight_of = rng.random(shape[0] * shape[1])
    weight_of[5] = 0.0  # an explicit zero weight stays an edge
    for src, dst in (all_grid_edges(shape, moves),
                     grid_edges(shape, moves, rng.random(shape) < 0.7)):
        ours = csr_from_edges(src, dst, weight_of[dst], weight_of.size)
        ref = sp.csr_matrix((weight_of[dst], (src, dst)), shape=ours.shape)
        assert np.array_equal(ours.indptr, ref.indptr)
        assert np.array_equal(ours.indices, ref.indices)
        assert np.array_equal(ours.data, ref.data)
        assert ours.nnz == src.size


def test_one_edge_tie_test_agrees_with_the_vectorised_one():
    """The backtrack's scalar tie test and the vectorised one give the same verdicts,
    exact ties, near ties at TIE_RTOL, misses and unreachable (inf) sources included."""
    from actor.planner import TIE_RTOL, is_tight, is_tight_one

    rng = np.random.default_rng(11)
    du = rng.random(400) * 50
    cv = rng.random(400)
    dv = du + cv + rng.choice([0.0, 0.5, 2.0, -2.0], size=400) * TIE_RTOL * (1 + du + cv)
    du[::37] = np.inf
    vec = is_tight(du, cv, dv)
    one = [is_tight_one(a, b, c)
           for a, b, c in zip(du.tolist(), cv.tolist(), dv.tolist(), strict=True)]
    assert vec.tolist() == one
    assert 0 < sum(one) < len(one)

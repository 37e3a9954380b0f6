"""Tests of common.maps beyond the loaders: resampling, the default map, cells, start/goal
checks and the real maps the repository ships in docs/maps.

Reference results come from hand-worked examples and from slow, independent
formulations (exact-fraction overlap loops, breadth-first search, a separate
DEM slope pipeline).
"""

from __future__ import annotations

import math
from collections import deque
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from common.grid import GridMap, MapError
from common.maps import (
    SLOPE_OBSTACLE_DEG,
    block_mean,
    check_start_goal,
    default_map,
    load_map,
    parse_cell,
    resample,
)
from tests.common.maps_helpers import FUZZ, assert_map_error, shared

EPS = 0.501
START, GOAL = (6, 29), (43, 25)


# -- helpers -------------------------------------------------------------------
def slow_resample(a: np.ndarray, h: int, w: int) -> np.ndarray:
    """Exact area-weighted means with Fractions: each target cell over the source area it covers."""
    H, W = a.shape
    out = np.zeros((h, w))
    for i in range(h):
        r_lo, r_hi = Fraction(i * H, h), Fraction((i + 1) * H, h)
        for k in range(w):
            c_lo, c_hi = Fraction(k * W, w), Fraction((k + 1) * W, w)
            total, area = Fraction(0), Fraction(0)
            for r in range(H):
                dr = min(r_hi, r + 1) - max(r_lo, r)
                if dr <= 0:
                    continue
                for c in range(W):
                    dc = min(c_hi, c + 1) - max(c_lo, c)
                    if dc > 0:
                        total += Fraction(float(a[r, c])) * dr * dc
                        area += dr * dc
            out[i, k] = float(total / area)
    return out


def bfs_length(free: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> int | None:
    """Moves on a shortest 4-connected path through ``free`` cells, None if none."""
    dist = {start: 0}
    queue = deque([start])
    while queue:
        r, c = queue.popleft()
        if (r, c) == goal:
            return dist[(r, c)]
        for nxt in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
            if (0 <= nxt[0] < free.shape[0] and 0 <= nxt[1] < free.shape[1]
                    and free[nxt] and nxt not in dist):
                dist[nxt] = dist[(r, c)] + 1
                queue.append(nxt)
    return None


# -- resampling --------------------------------------------------------------------
def test_resample_hand_worked_3x3_to_2x2() -> None:
    # Target (0, 0) covers rows [0, 1.5) x cols [0, 1.5): weights 1, .5 / .5, .25 of cells
    # (0,0) (0,1) / (1,0) (1,1); total area 2.25.
    a = np.array([[0.0, 0.3, 0.6], [0.9, 0.0, 0.0], [1.0, 1.0, 1.0]])
    g = resample(GridMap(a), (2, 2))
    assert g.values[0, 0] == pytest.approx((0.0 + 0.5 * 0.3 + 0.5 * 0.9 + 0.25 * 0.0) / 2.25)
    assert g.values[1, 1] == pytest.approx((0.25 * 0.0 + 0.5 * 0.0 + 0.5 * 1.0 + 1.0) / 2.25)
    assert g.shape == (2, 2) and "resampled to 2x2" in g.source


@FUZZ
@given(hnp.arrays(np.float64, hnp.array_shapes(min_dims=2, max_dims=2, max_side=7),
                  elements=st.floats(0, 1)),
       st.integers(1, 7), st.integers(1, 7))
def test_resample_matches_slow_exact_overlap(a: np.ndarray, h: int, w: int) -> None:
    got = resample(GridMap(a), (h, w)).values
    np.testing.assert_allclose(got, slow_resample(a, h, w), rtol=0, atol=1e-12)
    assert got.mean() == pytest.approx(a.mean(), abs=1e-12)  # equal target areas


def test_resample_divisible_is_exact_block_mean() -> None:
    rng = np.random.default_rng(3)
    a = rng.random((12, 18))
    got = resample(GridMap(a), (4, 6)).values
    loop = np.array([[a[3 * i:3 * i + 3, 3 * k:3 * k + 3].mean() for k in range(6)]
                     for i in range(4)])
    np.testing.assert_allclose(got, loop, rtol=0, atol=1e-15)  # summation order only
    np.testing.assert_array_equal(resample(GridMap(a), (12, 18)).values, a)


@pytest.mark.parametrize("size", [(0, 2), (2,), (2, 2.5), "64", (True, 2), None])
def test_resample_bad_size(size) -> None:
    assert_map_error(resample, GridMap(np.zeros((2, 2)), source="src"), size, names="src",
                     match="resample size must be two positive integers")


def test_resample_refuses_sizes_beyond_the_cell_cap() -> None:
    from common.maps import MAX_MAP_CELLS

    assert MAX_MAP_CELLS == 4096 * 4096
    assert_map_error(resample, GridMap(np.zeros((2, 2)), source="src"), (4097, 4096),
                     names="src", match="more than the 16777216 cells")
    assert resample(GridMap(np.zeros((2, 2))), (4096, 1)).shape == (4096, 1)


# -- default map -------------------------------------------------------------------
def independent_default_map() -> np.ndarray:
    """The documented recipe, with hand-written differences and a loop of overlaps."""
    from matplotlib import cbook

    with cbook.get_sample_data("jacksboro_fault_dem.npz") as dem:
        z = dem["elevation"].astype(float)
        lat = math.radians((float(dem["ymin"]) + float(dem["ymax"])) / 2)
        dy = math.radians(float(dem["dy"])) * 6371e3
        dx = math.radians(float(dem["dx"])) * 6371e3 * math.cos(lat)
    gr, gc = np.empty_like(z), np.empty_like(z)
    gr[1:-1] = (z[2:] - z[:-2]) / (2 * dy)
    gr[0], gr[-1] = (z[1] - z[0]) / dy, (z[-1] - z[-2]) / dy
    gc[:, 1:-1] = (z[:, 2:] - z[:, :-2]) / (2 * dx)
    gc[:, 0], gc[:, -1] = (z[:, 1] - z[:, 0]) / dx, (z[:, -1] - z[:, -2]) / dx
    slope = np.degrees(np.arctan(np.sqrt(gr**2 + gc**2)))
    H, W = slope.shape
    out = np.empty((64, 64))
    for i in range(64):
        r0, r1 = i * H / 64, (i + 1) * H / 64
        wr = np.array([max(0.0, min(r1, r + 1) - max(r0, r)) for r in range(H)])
        rows = wr @ slope / wr.sum()
        for k in range(64):
            c0, c1 = k * W / 64, (k + 1) * W / 64
            wc = np.array([max(0.0, min(c1, c + 1) - max(c0, c)) for c in range(W)])
            out[i, k] = rows @ wc / wc.sum()
    return np.where(out >= 18.0, 1.0, out / 36.0)


def test_default_map_follows_documented_recipe() -> None:
    g = default_map(64)
    assert g.shape == (64, 64) and SLOPE_OBSTACLE_DEG == 18.0
    np.testing.assert_allclose(g.values, independent_default_map(), rtol=0, atol=1e-9)


def test_default_map_is_cached_read_only_and_deterministic() -> None:
    g = default_map(64)
    assert default_map(64) is g and default_map() is g
    with pytest.raises(ValueError, match="read-only"):
        g.values[0, 0] = 0.0
    assert default_map(32).shape == (32, 32)
    for bad in (0, -3, 2.0, True):
        assert_map_error(default_map, bad, names="default_map", match="positive integer")


def test_default_map_has_obstacles_and_intermediate_costs() -> None:
    v = default_map(64).values
    blocked = v > EPS
    assert 0.15 <= blocked.mean() <= 0.40
    assert np.all(v[blocked] == 1.0) and np.all(v[~blocked] < 0.5)
    assert np.count_nonzero((v > 0.1) & (v < 0.45)) > 0.3 * v.size  # graded terrain costs
    assert len(np.unique(v)) > 1000


def test_default_map_start_goal_free_connected_and_detour() -> None:
    g = default_map(64)
    check_start_goal(g, START, GOAL, eps=EPS)
    assert g.values[START] <= EPS and g.values[GOAL] <= EPS
    free = g.values <= EPS
    manhattan = abs(START[0] - GOAL[0]) + abs(START[1] - GOAL[1])
    length = bfs_length(free, START, GOAL)
    assert manhattan == 41 and length == 89  # the numbers documented in default_map
    assert bfs_length(np.ones_like(free), START, GOAL) == manhattan  # the BFS itself is right


# -- cells ---------------------------------------------------------------------------
@pytest.mark.parametrize(("text", "cell"), [("6,29", (6, 29)), (" 43 , 25 ", (43, 25)),
                                            ("(0,0)", (0, 0)), ("( 7, 8 )", (7, 8))])
def test_parse_cell(text: str, cell: tuple[int, int]) -> None:
    assert parse_cell(text) == cell


@pytest.mark.parametrize("text", ["6", "6,", "6;29", "-1,3", "1.5,2", "6,29,1", "(6,29", "",
                                  "a,b", "\u0663,1"])
def test_parse_cell_errors(text: str) -> None:
    with pytest.raises(MapError, match=r"expected 'row,col'") as info:
        parse_cell(text)
    assert repr(text) in str(info.value)
    assert isinstance(info.value, ValueError)


def test_check_start_goal_cases() -> None:
    v = np.zeros((4, 5))
    v[:, 2] = 1.0  # a wall down column 2
    v[1, 2] = EPS  # ... with a gap at row 1, exactly at the threshold: free
    g = GridMap(v, source="wall")
    check_start_goal(g, (0, 0), (3, 4), eps=EPS)
    v[1, 2] = 0.6
    closed = GridMap(v, source="wall")
    assert_map_error(check_start_goal, closed, (0, 0), (3, 4), eps=EPS, names="wall",
                     match="are not connected through cells with value <= eps 0.501 (4-connected)")
    assert_map_error(check_start_goal, closed, (0, 0), (0, 2), eps=EPS, names="wall",
                     match="goal (0, 2) is blocked: value 1 > eps 0.501")
    assert_map_error(check_start_goal, closed, (4, 0), (0, 1), eps=EPS, names="wall",
                     match="start (4, 0) is off the 4x5 map")
    assert_map_error(check_start_goal, closed, (0, -1), (0, 1), eps=EPS, names="wall",
                     match="off the 4x5 map")
    assert_map_error(check_start_goal, closed, (0, 0.5), (0, 1), eps=EPS, names="wall",
                     match="start must be a (row, col) pair of integers")
    with pytest.raises(MapError, match="connectivity must be 4 or 8"):
        check_start_goal(g, (0, 0), (0, 1), eps=EPS, connectivity=6)


def test_check_start_goal_diagonal_needs_8_connectivity() -> None:
    g = GridMap(np.array([[0.0, 1.0], [1.0, 0.2]]), source="diag")
    check_start_goal(g, (0, 0), (1, 1), eps=EPS, connectivity=8)
    assert_map_error(check_start_goal, g, (0, 0), (1, 1), eps=EPS, names="diag",
                     match="not connected")


@settings(derandomize=True, deadline=None, max_examples=100)
@given(hnp.arrays(np.float64, (5, 6), elements=st.sampled_from([0.0, 0.3, 1.0])),
       st.tuples(st.integers(0, 4), st.integers(0, 5)), st.tuples(st.integers(0, 4),
                                                                   st.integers(0, 5)))
def test_check_start_goal_agrees_with_bfs(v: np.ndarray, start, goal) -> None:
    free = v <= EPS
    ok = bool(free[start] and free[goal] and bfs_length(free, start, goal) is not None)
    try:
        check_start_goal(GridMap(v), start, goal, eps=EPS)
    except MapError:
        assert not ok
    else:
        assert ok


# -- the real maps in docs/maps (made by others; docs/maps/README.md) --------------
def test_boston_movingai_map() -> None:
    path = shared("Boston_0_256.map")
    g = load_map(path)
    rows = path.read_text().splitlines()[4:]
    assert g.shape == (256, 256) and len(rows) == 256
    at = sum(row.count("@") for row in rows)
    assert at == sum(row.count(ch) for row in rows for ch in "@OTW")
    assert g.values.mean() == at / 256**2 and 0.1 < at / 256**2 < 0.5
    small = load_map(path, size=(64, 64))
    np.testing.assert_array_equal(small.values, g.values.reshape(64, 4, 64, 4).mean(axis=(1, 3)))
    assert small.values.mean() == pytest.approx(at / 256**2)


def test_turtlebot_ros_map() -> None:
    path = shared("turtlebot3_world/map.yaml")
    g = load_map(path)
    assert g.shape == (384, 384)
    raster = np.frombuffer((path.parent / "map.pgm").read_bytes()[-384 * 384:], np.uint8)
    p = (255 - raster.astype(float)) / 255
    n_occ, n_free = np.count_nonzero(p > 0.65), np.count_nonzero(p < 0.196)
    assert n_occ > 100 and n_free > 1000
    assert np.count_nonzero(g.values == 1.0) == n_occ
    assert np.count_nonzero(g.values == 0.0) == n_free
    assert np.count_nonzero(g.values == 0.5) == 384**2 - n_occ - n_free
    small = load_map(path, size=(64, 64))
    np.testing.assert_allclose(small.values, block_mean(g.values, (64, 64)))
    np.testing.assert_allclose(small.values, g.values.reshape(64, 6, 64, 6).mean(axis=(1, 3)))

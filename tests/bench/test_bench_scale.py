"""``tde bench scale``: its round loop is the simulator's, its JSON has every field, and the
speed-ups it measures (path weights, planner, decoder) leave every result bit for bit."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order, dijkstra

import bench.scale as scale
import common.decoding.conic as pc
from actor import grid_graph as gg
from actor import planner as pl
from bench.scale import Config, measure, setup, timed_rounds
from common.decoding import IncrementalDecoder
from common.uncertainty import bound_from_interval, tighten
from common.weights import nearest_node_pairs, path_weights
from sim.episode import run_episode

TINY = (Config("24x24", 24, 2), Config("32x32", 32, 2, ell=1))


def test_timed_rounds_run_the_episode_that_run_episode_runs():
    cfg = TINY[0]
    grid, params, meth, starts = setup(cfg, 0)
    params = params.replace(T=3)
    actor_s, sensor_s, actor = timed_rounds(grid, params, meth, starts, rounds=10_000)
    ref = run_episode(grid, params, meth, starts)
    assert actor.trajectory == ref.actor_path and actor.at_goal == ref.reached_goal
    assert len(actor_s) == len(sensor_s) == ref.steps
    assert all(s > 0 for s in sensor_s[: params.T + 1]) and not any(sensor_s[params.T + 1:])
    assert dict(actor.stats.body_bits) == ref.bits_per_sensor


def test_measure_reports_consistent_figures():
    r = measure(TINY[0], 0, 3, progress=False)
    assert r["rounds"] == 3 and r["sensors"] == 2 and r["map"] == [24, 24]
    assert r["round_s_median"] >= max(r["actor_s_median"], r["sensor_s_median"]) > 0
    assert r["round_s_max"] >= r["round_s_median"]
    assert r["peak_rss_mb"] > 0


def test_json_output_has_every_field_per_configuration(monkeypatch, capsys):
    monkeypatch.setattr(scale, "CONFIGS", TINY)
    parser = argparse.ArgumentParser()
    scale.add_arguments(parser)
    assert scale.run(parser.parse_args(["--json", "--rounds", "2"])) == 0
    out = json.loads(capsys.readouterr().out)
    for cfg in TINY:
        r = out[cfg.name]
        for key in ("round_s_median", "actor_s_median", "sensor_s_median", "rounds",
                    "peak_rss_mb"):
            assert key in r, key
        assert r["rounds"] == 2 and r["sensors"] == cfg.sensors and r["ell"] == cfg.ell
        assert r["round_s_median"] >= r["actor_s_median"] > 0
        assert r["round_s_median"] >= r["sensor_s_median"] > 0
        assert r["peak_rss_mb"] > 0  # measured in its own spawned process
    assert out["target_round_s"] == scale.TARGET_S
    assert out["round_to_target"] == pytest.approx(out[TINY[0].name]["round_s_median"])


# -- the speed-ups `bench scale` measures keep every result bit for bit ----------------


def _reference_weights(path, shape, v):
    """Eq. (path_weights) by the direct minimum over every (cell, node) pair."""
    nodes = np.asarray(path, dtype=np.int64).reshape(-1, 2)  # the valid paths made below
    if len(nodes) == 0:
        return np.zeros(shape)
    d2, k = nearest_node_pairs(nodes, shape)
    return ((k + 1) / len(nodes) * np.exp(-d2 / (2.0 * v))).reshape(shape)


def _walk(rng, H, W, n):
    r, c = int(rng.integers(H)), int(rng.integers(W))
    path = [(r, c)]
    for _ in range(n - 1):
        dr, dc = ((0, 1), (1, 0), (0, -1), (-1, 0))[int(rng.integers(4))]
        r, c = min(max(r + dr, 0), H - 1), min(max(c + dc, 0), W - 1)
        path.append((r, c))
    return path


def test_path_weights_equal_the_pairwise_minimum_bit_for_bit():
    rng = np.random.default_rng(0)
    for trial in range(400):
        H, W = (int(s) for s in rng.integers(1, 40, size=2))
        n = int(rng.integers(1, 80))
        path = (_walk(rng, H, W, n) if trial % 2 else
                [(int(rng.integers(H)), int(rng.integers(W))) for _ in range(n)])
        v = float(rng.choice([0.05, 0.5, 3.33, 40.0, 1e6]))
        assert path_weights(path, (H, W), v=v).tobytes() == \
            _reference_weights(path, (H, W), v).tobytes(), (H, W, n, v)
    path = _walk(rng, 256, 256, 700)
    assert path_weights(path, (256, 256), v=3.33).tobytes() == \
        _reference_weights(path, (256, 256), 3.33).tobytes()


def _reference_plan(xhat, start, goal, *, a, eps, connectivity, allow_blocked, observed):
    """actor.planner.plan_path with the tight graph built edge by edge and its hops from
    scipy's unweighted Dijkstra (the planner before the speed-up)."""
    cost = pl.cell_cost(xhat, a=a, eps=eps)
    if observed is not None:
        cost = pl.tiered_cost(cost, observed, a=a, eps=eps)
    H, W = cost.shape
    moves = pl.MOVES_8 if connectivity == 8 else pl.MOVES_4
    allowed = np.ones(cost.shape, bool) if allow_blocked else np.asarray(xhat) <= eps
    if not (allowed[start] and allowed[goal]):
        return None
    src, dst = gg.all_grid_edges(cost.shape, moves) if allow_blocked else gg.grid_edges(
        cost.shape, moves, allowed)
    c = cost.reshape(-1)
    si, gi = start[0] * W + start[1], goal[0] * W + goal[1]
    dist = dijkstra(gg.csr_from_edges(src, dst, c[dst], c.size), directed=True, indices=si)
    if not np.isfinite(dist[gi]):
        return None
    tight = pl.is_tight(dist[src], c[dst], dist[dst])
    hops = dijkstra(gg.csr_from_edges(src[tight], dst[tight], np.ones(int(tight.sum())), c.size),
                    directed=True, indices=si, unweighted=True)
    d, cl, hp = dist.tolist(), c.tolist(), hops.tolist()
    path, v = [gi], gi
    while v != si:
        r, col = divmod(v, W)
        for dr, dc in moves:
            pr, pc = r + dr, col + dc
            if 0 <= pr < H and 0 <= pc < W:
                u = pr * W + pc
                if hp[u] == hp[v] - 1 and pl.is_tight_one(d[u], cl[v], d[v]):
                    break
        else:
            raise AssertionError("lost")
        path.append(u)
        v = u
    out = tuple((j // W, j % W) for j in reversed(path))
    assert math.isfinite(pl.path_cost(xhat, out, a=a, eps=eps))
    return out


def test_planner_paths_equal_the_edge_by_edge_tight_graph():
    rng = np.random.default_rng(1)
    for trial in range(300):
        H, W = (int(s) for s in rng.integers(1, 25, size=2))
        kind = trial % 3
        x = (rng.random((H, W)) if kind == 0 else  # ties: few distinct values, flat regions
             rng.choice([0.0, 0.25, 0.5, 1.0], size=(H, W)) if kind == 1 else
             np.where(rng.random((H, W)) < 0.2, 1.0, 0.5))
        kw = dict(a=float(rng.choice([0.0, 0.025])), eps=0.501,
                  connectivity=int(rng.choice([4, 8])), allow_blocked=bool(rng.random() < 0.7))
        observed = rng.random((H, W)) < 0.1 if rng.random() < 0.5 else None
        s, g = ((int(rng.integers(H)), int(rng.integers(W))) for _ in range(2))
        got = pl.plan_path(x, s, g, observed_blocked=observed, **kw)
        want = _reference_plan(x, s, g, observed=observed, **kw)
        assert got.path == want, (trial, kw)
        if want is not None:  # and the cost is path_cost's
            assert got.cost == pl.path_cost(x, want, a=kw["a"], eps=kw["eps"])


def test_bfs_depth_equals_unweighted_dijkstra():
    rng = np.random.default_rng(2)
    for _ in range(200):
        n, m = int(rng.integers(1, 50)), int(rng.integers(0, 150))
        a, b = rng.integers(0, n, m), rng.integers(0, n, m)
        g = sp.csr_matrix((np.ones(m), (a, b)), shape=(n, n))
        root = int(rng.integers(n))
        want = dijkstra(g, directed=True, indices=root, unweighted=True)
        assert np.array_equal(gg.bfs_depth(g, root), want)
        order, pred = breadth_first_order(g, root, directed=True, return_predecessors=True)
        jumped = np.full(n, np.inf)
        jumped[order] = gg.jump_depth(order, pred, n)[order]  # the fallback agrees too
        assert np.array_equal(jumped, want)


def _reference_classes(p):
    """common.decoding.conic.symmetry_classes as a loop over the variables."""
    Gc = sp.csc_matrix(p.G)
    Gc.sort_indices()
    ind, dat, ptr = Gc.indices, Gc.data, Gc.indptr
    live = np.flatnonzero(p.var >= 0)
    o = np.lexsort((p.cone[live], p.var[live]))
    ev, ec = p.var[live][o], p.cone[live][o]
    cptr = np.searchsorted(ev, np.arange(p.n + 1))
    box = np.stack([p.lo, p.hi, p.c], axis=1)
    seen: dict[tuple, int] = {}
    cls = np.empty(p.n, dtype=np.int64)
    for j in range(p.n):
        key = (ind[ptr[j]:ptr[j + 1]].tobytes(), dat[ptr[j]:ptr[j + 1]].tobytes(),
               ec[cptr[j]:cptr[j + 1]].tobytes(), box[j].tobytes())
        cls[j] = seen.setdefault(key, len(seen))
    return cls, np.bincount(cls, minlength=len(seen))


def test_symmetry_classes_and_candidate_bounds_equal_their_direct_forms(monkeypatch):
    problems, bounds = [], 0
    classes = pc.symmetry_classes

    def recording(p):
        problems.append(p)
        return classes(p)

    with_candidate = IncrementalDecoder.uncertainty_bound_with

    def checked(self, cand):
        nonlocal bounds
        lower, upper = self.uncertainty_interval()  # new arrays, observations applied
        tighten(lower, upper, cand)
        seen = ~np.isnan(self.exact)
        lower[seen] = upper[seen] = np.clip(self.exact[seen], 0.0, 1.0)
        got = with_candidate(self, cand)
        assert got.tobytes() == bound_from_interval(lower, upper).tobytes()
        bounds += 1
        return got

    monkeypatch.setattr(pc, "symmetry_classes", recording)
    monkeypatch.setattr(IncrementalDecoder, "uncertainty_bound_with", checked)
    grid, params, meth, starts = setup(TINY[1], 0)
    timed_rounds(grid, params, meth, starts, rounds=8)
    assert problems and bounds
    merged = 0
    for p in problems:
        got, want = classes(p), _reference_classes(p)
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
        merged += int((want[1] > 1).any())
    assert merged  # some problem had interchangeable variables

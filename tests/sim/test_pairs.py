"""sim.pairs (the start/goal rule) and the realmap scenario's per-episode C_max."""

from __future__ import annotations

import numpy as np
import pytest

from common.grid import GridMap, MapError
from sim.pairs import draw_start_goal, free_region, min_pair_distance


def _two_rooms() -> GridMap:
    v = np.zeros((12, 12))
    v[:, 5] = 1.0  # a wall splits the map: left room 12 x 5, right room 12 x 6
    return GridMap(v, source="two rooms")


def test_pairs_lie_in_the_largest_free_region_half_the_map_apart():
    grid = _two_rooms()
    region = {tuple(c) for c in free_region(grid, eps=0.501).tolist()}
    assert region == {(r, c) for r in range(12) for c in range(6, 12)}
    # the region is 12 x 6 cells: half its mean side is (12 + 6) / 4
    assert min_pair_distance(free_region(grid, eps=0.501)) == 4.5
    for i in range(20):
        s, g = draw_start_goal(grid, 3, i, eps=0.501)
        assert s in region and g in region
        assert abs(s[0] - g[0]) + abs(s[1] - g[1]) >= 4.5
        assert draw_start_goal(grid, 3, i, eps=0.501) == (s, g)  # a rule, not luck
    assert draw_start_goal(grid, 3, 0, eps=0.501) != draw_start_goal(grid, 4, 0, eps=0.501)


def test_a_map_without_a_far_pair_is_refused_naming_it():
    v = np.ones((10, 10))
    v[0, 0] = 0.0  # one free cell: no pair (any larger region has one far enough apart)
    with pytest.raises(MapError, match="tiny"):
        draw_start_goal(GridMap(v, source="tiny"), 0, 0, eps=0.501)
    with pytest.raises(MapError, match="no traversable"):
        draw_start_goal(GridMap(np.ones((4, 4)), source="walls"), 0, 0, eps=0.501)


def test_realmap_ratios_use_each_episodes_own_uninformed_cost():
    from common.maps import default_map
    from common.params import Params
    from sim.experiments import SCENARIOS, Scenario, run_scenario

    grid = default_map(32)
    full = SCENARIOS["realmap"]
    two = Scenario(full.name, full.n_sensors, (full.variants[0], full.variants[-1]))
    rows, summary = run_scenario(two, grid, Params(T=1), sims=2, seed=5, pairs=True)
    assert summary["pairs"] == "random" and summary["sims"] == 2
    starts = {r["sim"]: r["start"] for r in rows}
    assert starts[0] != starts[1]
    for lab, m in summary["methods"].items():
        mine = [r for r in rows if r["method"] == lab]
        assert m["r_cost"] == pytest.approx(np.mean([r["cost"] / r["c_max"] for r in mine]))
        assert all(r["c_opt"] <= r["cost"] + 1e-9 for r in mine)  # nobody beats the floor
    single = [r for r in rows if r["method"].startswith("Task-Driven")]
    assert all(len(r["starts"].split(";")) == 1 for r in single)
    assert 0 < summary["r_cost_floor"] <= 1


def test_experiment_diagnose_writes_one_line_per_run(tmp_path):
    import json

    from deploy.main import main

    out = tmp_path / "rm"
    rc = main(["experiment", "realmap", "--map-size", "32", "--pairs", "random", "--sims", "1",
               "--workers", "1",
               "--set", "T=1", "--set", "max_actor_steps=400", "--diagnose", "--out", str(out)])
    assert rc == 0
    lines = [json.loads(x) for x in (out / "diagnosis.jsonl").read_text().splitlines()]
    rows = (out / "episodes.csv").read_text().splitlines()
    assert len(lines) == len(rows) - 1 == 5  # one per method, the header aside
    assert "diagnosis" not in rows[0]
    for d in lines:
        assert d["sentence"].startswith("cost ") and "x Uninformed" in d["sentence"]
        sent = sum(v for s in d["templates"].values() for v in s["counts"].values())
        assert sent == (2 if d["method"].startswith("Task-Driven") else 6)  # T + 1 each

"""``tde bench cluster --json`` (bench/cluster.py) on the smallest map: the documented keys,
the 1- and 2-worker results identical, and the projection's arithmetic."""

from __future__ import annotations

import json

import pytest

from bench.cluster import PROJECTED_WORKERS, projection
from tests.sim.test_cluster import BOSTON, tde

pytestmark = pytest.mark.system
pytest.importorskip("distributed")


def test_the_projection_divides_the_runs_by_the_workers() -> None:
    p = projection(900, 2.0, 30.0, 10.0)
    assert p == {"1": 900 * 2.01, "4": 900 * 2.01 / 4, "16": 900 * 2.01 / 16, "64": 30.0}


def test_bench_cluster_json() -> None:
    res = tde("bench", "cluster", "--json", "--map", str(BOSTON), "--map-size", "32",
              "--start", "4,6", "--goal", "28,30", "--set", "T=6", "--overhead-tasks", "20")
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["identical_results"] is True
    assert out["workers_1"]["episode_runs"] == out["workers_2"]["episode_runs"] == 9
    assert out["reproduction_episode_runs"] == 900
    assert set(out["projected_full_reproduction_s"]) == {str(w) for w in PROJECTED_WORKERS}
    assert out["task_overhead_ms"] > 0 and out["mean_episode_s"] > 0
    assert out["machine"]["cpus"] >= 1

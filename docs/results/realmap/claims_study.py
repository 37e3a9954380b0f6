"""The measurement behind ``plan_on = "majority"`` (docs/results.md, "majority"), as run.

At every plan of the paper's planner (``plan_on = "decode"``, Greedy, 3 Sensors), the
*claimed walls*: cells Sensor data cover and the Actor has not seen, with ``xhat > eps``
and ``lower <= eps`` (a wall by the decode, not proved). For each, the least Cantelli
bound on the traversable share of a window containing it
(:func:`common.uncertainty.free_share_bound`) and whether the true cell is blocked.
Episodes 0-5 of the committed Scenario 1 runs (64 x 64, the paper's parameters) and
episodes 0, 1, 2 and 13 of the terrain at 128 x 128 (the pairs and Sensor starts of
``terrain128_decode_episodes.csv``, the drone parameters of docs/results.md). Output: the
table of docs/results.md, as in ``claims_study.txt`` beside this file (a few minutes).

    .venv/bin/python docs/results/realmap/claims_study.py > claims_study.txt
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT))

import actor.node as actor_node  # noqa: E402
from common.maps import default_map  # noqa: E402
from common.methods import method  # noqa: E402
from common.params import Params  # noqa: E402
from common.uncertainty import free_share_bound  # noqa: E402
from sim.episode import run_episode  # noqa: E402

BINS = ((0.0, 0.25, "below 1/4"), (0.25, 0.5, "1/4 to 1/2"), (0.5, 0.75, "1/2 to 3/4"),
        (0.75, 1.01, "3/4 and above"))


def claims_of(grid, params: Params, starts) -> list[tuple[float, bool]]:
    """(bound, blocked) of every claimed wall at every plan of one episode."""
    out: list[tuple[float, bool]] = []
    plan = actor_node.ActorLogic.plan

    def watched(self, t, active):
        msg = plan(self, t, active)
        eps = self.params.eps
        xhat = self.estimate().reshape(-1)
        lower, _ = self.decoder.uncertainty_interval()
        sensed = self.sensor_informed().reshape(-1)
        q = np.ones(xhat.size)
        for ab in self.decoder.added_since(0):
            cells, qi = free_share_bound(ab, eps)
            np.minimum.at(q, cells, qi)
        claimed = np.flatnonzero(sensed & (xhat > eps) & (lower <= eps))
        truth = grid.values.reshape(-1)
        out.extend(zip(q[claimed].tolist(), (truth[claimed] > eps).tolist(), strict=True))
        return msg

    actor_node.ActorLogic.plan = watched
    try:
        run_episode(grid, params, method("greedy"), starts)
    finally:
        actor_node.ActorLogic.plan = plan
    return out


def rows(path: Path, ep: set[int]) -> list[dict]:
    """The Greedy rows of episodes ``ep`` of an episodes CSV."""
    with open(path, newline="") as f:
        return [r for r in csv.DictReader(f) if r["method"] == "Greedy" and int(r["sim"]) in ep]


def cell(text: str) -> tuple[int, int]:
    r, c = text.split(",")
    return int(r), int(c)


def main() -> None:
    results = {}
    s1 = rows(ROOT / "docs/results/scenario1_episodes.csv", set(range(6)))
    grid = default_map(64)
    results["64 x 64"] = [c for r in s1 for c in claims_of(
        grid, Params(plan_on="decode"), [cell(s) for s in r["starts"].split(";")])]
    t128 = rows(ROOT / "docs/results/realmap/terrain128_decode_episodes.csv", {0, 1, 2, 13})
    grid = default_map(128)
    drones = dict(sensor_speed=2, v=13.32, sensor_start_radius=32, max_actor_steps=2000)
    results["terrain 128"] = [c for r in t128 for c in claims_of(
        grid, Params(plan_on="decode", start=cell(r["start"]), goal=cell(r["goal"]), **drones),
        [cell(s) for s in r["starts"].split(";")])]
    print("| Cantelli bound on the window's traversable share | "
          + " | ".join(f"{name}: claimed cells, blocked" for name in results) + " |")
    print("|---|" + "---|" * len(results))
    for lo, hi, label in BINS:
        row = []
        for claims in results.values():
            a = np.array(claims)
            m = (a[:, 0] >= lo) & (a[:, 0] < hi)
            row.append(f"{int(m.sum()):,}".replace(",", " ") + f", {100 * a[m, 1].mean():.0f} %")
        print(f"| {label} | " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()

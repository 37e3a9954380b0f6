"""The selection runs of docs/results.md ("Choosing the planner's default"), as run.

One episode per (map, episode, plan_on mode, method): start and goal by sim.pairs
(seed 0), 3 Sensor starts from ``default_rng([0, i])`` within 16 cells of the start
(``draw_sensor_starts``' default radius, not the ``sensor_start_radius`` of ``extra``),
tde with l = 2, Uninformed once per episode (every mode but ``lower`` leaves it as the
paper's). Maps: Boston at 256 x 256 with the drone parameters of docs/results.md, the
built-in terrain map at 64 x 64 with the paper's. Output: one JSON line per run, as in
``selection.jsonl`` beside this file.

    .venv/bin/python docs/results/realmap/selection.py > selection.jsonl
"""

from __future__ import annotations

import json
import multiprocessing as mp
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
DRONES = {"sensor_speed": 4, "v": 53.3, "sensor_start_radius": 64, "max_actor_steps": 4000}
MODES = ("decode", "interval", "interval-calibrated", "clip-calibrated", "calibrated")


def tasks() -> list[tuple]:
    out = []
    for i in range(7):
        out.append(("terrain64", i, "decode", "uninformed", 1, {}))
        out += [("terrain64", i, m, "tde", 2, {}) for m in MODES]
        if i < 6:
            out.append(("boston256", i, "decode", "uninformed", 1, DRONES))
            out += [("boston256", i, m, "tde", 2, DRONES) for m in MODES]
    return out


def run(task: tuple) -> dict:
    sys.path.insert(0, str(ROOT))
    import numpy as np

    from common.maps import default_map, load_map
    from common.methods import draw_sensor_starts, method
    from common.params import Params
    from sim.episode import run_episode
    from sim.pairs import draw_start_goal

    name, i, mode, meth, ell, extra = task
    grid = (load_map(ROOT / "docs" / "maps" / "Boston_0_256.map") if name == "boston256"
            else default_map(64))
    start, goal = draw_start_goal(grid, 0, i, eps=Params().eps)
    p = Params(start=start, goal=goal, plan_on=mode, ell=ell, **extra)
    n = 0 if meth == "uninformed" else 3
    starts = draw_sensor_starts(np.random.default_rng([0, i]), n, grid.shape, 7, start)
    r = run_episode(grid, p, method(meth), starts)
    return {"map": name, "i": i, "mode": mode, "method": meth, "ell": ell, "extra": extra,
            "cost": r.cost, "steps": r.steps, "ok": r.reached_goal, "bits": r.bits_total}


if __name__ == "__main__":
    with mp.get_context("spawn").Pool(2) as pool:
        for row in pool.imap(run, tasks()):
            print(json.dumps(row), flush=True)

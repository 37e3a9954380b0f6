"""``tde bench cluster``: Tables 1-2 episode runs on a local Dask cluster (sim/cluster.py).

Measures, through the executor ``tde experiment --cluster`` uses: the episode throughput
with 1 and with 2 local workers (``local:1``, ``local:2``) on ``--sims`` episodes of every
column of Tables 1 and 2 (AS and FI in both square directions: 9 episode runs per
episode), the two runs' results compared; the scheduler's overhead per task
(``task_overhead_ms``: a round of trivial tasks on one worker, wall time per task); and
from the mean episode time of the 1-worker run, the projected time of the full
reproduction (``--reproduction-sims`` episodes per column: 900 episode runs for 100) on 1,
4, 16 and 64 workers: ``runs x (mean + overhead) / workers``, never below the longest
episode. Measured figures: ``README.md``, "Benchmarks".
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from typing import Any

from common.cli.argtypes import nonneg_int, pos_int
from sim.mission_args import add_map_arguments

#: The worker counts of the projection.
PROJECTED_WORKERS = (1, 4, 16, 64)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_map_arguments(p)
    p.add_argument("--sims", type=pos_int, default=1,
                   help="episodes of every Tables 1-2 column timed (default 1: 9 episode runs)")
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument("--overhead-tasks", type=pos_int, default=200,
                   help="trivial tasks timed for the per-task overhead (default 200)")
    p.add_argument("--reproduction-sims", type=pos_int, default=100,
                   help="episodes per column of the projected reproduction (default 100)")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def timed_task(shared: tuple, task: tuple) -> tuple[float, dict]:
    """One episode run on a worker and its wall seconds there."""
    from sim.experiments import run_shared_task

    t0 = time.perf_counter()
    row = run_shared_task(shared, task)
    return time.perf_counter() - t0, row


def trivial_task(_shared: Any, task: int) -> int:
    return task


def warm_up() -> None:
    """Import the episode's modules on a worker before anything is timed."""
    import sim.episode
    import sim.experiments  # noqa: F401


def _tables_tasks(grid, params, sims: int, seed: int) -> list[tuple]:
    from sim.experiments import SCENARIOS, scenario_tasks

    return [t for name in ("scenario1", "scenario2")
            for t in scenario_tasks(SCENARIOS[name], grid, params, sims=sims, seed=seed)]


def _measure(executor, tasks: list[tuple], shared: tuple) -> tuple[dict, list[dict]]:
    """Run ``tasks`` on ``executor``: throughput figures, and the rows in task order."""
    done: dict[int, tuple[float, dict]] = {}

    def take(k: int, result: tuple[float, dict]) -> None:
        done[k] = result
        print(f"bench cluster: {len(done)}/{len(tasks)} episode runs", file=sys.stderr,
              flush=True)

    executor.client.run(warm_up)
    t0 = time.perf_counter()
    executor(timed_task, tasks, shared, take)
    wall = time.perf_counter() - t0
    episode_s = [done[k][0] for k in range(len(tasks))]
    return ({"wall_s": wall, "episode_runs": len(tasks), "runs_per_s": len(tasks) / wall,
             "episode_s": episode_s}, [done[k][1] for k in range(len(tasks))])


def _overhead_ms(executor, n: int) -> float:
    t0 = time.perf_counter()
    executor(trivial_task, list(range(n)), 0, lambda k, r: None)
    return 1000.0 * (time.perf_counter() - t0) / n


def projection(runs: int, mean_s: float, longest_s: float, overhead_ms: float) -> dict:
    """Projected seconds of ``runs`` episode runs per worker count."""
    per_run = mean_s + overhead_ms / 1000.0
    return {str(w): max(runs * per_run / w, longest_s) for w in PROJECTED_WORKERS}


def run(args: argparse.Namespace) -> int:
    from sim.cluster import DaskExecutor
    from sim.experiments import SCENARIOS, shared_data
    from sim.mission_args import resolve_mission

    grid, params = resolve_mission(args)
    tasks = _tables_tasks(grid, params, args.sims, args.seed)
    shared = shared_data(grid, params)
    with DaskExecutor("local:1") as one:
        w1, rows1 = _measure(one, tasks, shared)
        overhead = _overhead_ms(one, args.overhead_tasks)
    with DaskExecutor("local:2") as two:
        w2, rows2 = _measure(two, tasks, shared)
    runs = args.reproduction_sims * sum(len(v.directions) for name in ("scenario1", "scenario2")
                                        for v in SCENARIOS[name].variants)
    mean_s = statistics.mean(w1["episode_s"])
    out = {
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                    "processor": platform.processor() or platform.machine(),
                    "python": platform.python_version()},
        "map": grid.source, "map_shape": list(grid.shape), "sims": args.sims,
        "workers_1": w1, "workers_2": w2,
        "speedup_2_workers": w2["runs_per_s"] / w1["runs_per_s"],
        "identical_results": rows1 == rows2,
        "task_overhead_ms": overhead,
        "mean_episode_s": mean_s, "longest_episode_s": max(w1["episode_s"]),
        "reproduction_episode_runs": runs,
        "projected_full_reproduction_s": projection(runs, mean_s, max(w1["episode_s"]),
                                                    overhead),
    }
    if args.json:
        print(json.dumps(out))
    else:
        _print(out)
    return 0 if out["identical_results"] else 1


def _print(out: dict) -> None:
    w1, w2 = out["workers_1"], out["workers_2"]
    print(f"{w1['episode_runs']} episode runs on {out['map']} {out['map_shape']}: "
          f"1 worker {w1['runs_per_s'] * 60:.2f} runs/min, 2 workers "
          f"{w2['runs_per_s'] * 60:.2f} runs/min ({out['speedup_2_workers']:.2f}x); "
          f"identical results: {out['identical_results']}")
    print(f"scheduler overhead per task: {out['task_overhead_ms']:.2f} ms; mean episode "
          f"{out['mean_episode_s']:.2f} s (longest {out['longest_episode_s']:.2f} s)")
    proj = ", ".join(f"{w} workers {s / 60:.1f} min"
                     for w, s in out["projected_full_reproduction_s"].items())
    print(f"projected reproduction ({out['reproduction_episode_runs']} episode runs): {proj}")

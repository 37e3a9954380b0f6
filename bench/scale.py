"""``tde bench scale``: one round's compute on a 256 x 256 map with 16 Sensors, and on 64 x 64.

Times the in-process simulator's node logic round by round (:func:`timed_rounds`): the
Actor's part of a round plus one Sensor's encoder step, what a round costs when the
Sensors run on their own machines, in wall seconds. Per configuration (:func:`setup`,
each in its own spawned process) the medians and the peak resident memory
(:func:`measure`). Target: at most ``TARGET_S`` = 1 s per round at 256 x 256 with 16
Sensors. Measured figures: ``README.md``, "Benchmarks".
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import resource
import statistics
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

from common.cli.argtypes import nonneg_int, pos_int

#: Target wall time of one 256 x 256 / 16-Sensor round (Actor + one Sensor), seconds.
TARGET_S = 1.0


@dataclass(frozen=True)
class Config:
    """One measured configuration."""

    name: str
    size: int  # map side (default_map(size))
    sensors: int
    ell: int = 2
    paper_pair: bool = False  # the paper's start and goal instead of sim.pairs' draw


CONFIGS = (Config("256x256", 256, 16), Config("64x64", 64, 3, paper_pair=True))


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rounds", type=pos_int, default=20,
                   help="rounds measured per configuration, from t = 0 (default 20)")
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument("--json", action="store_true", help="print one JSON object")


def setup(cfg: Config, seed: int):
    """(grid, params, method, Sensor starts) of ``cfg``.

    ``256x256``: the built-in terrain map at 256 x 256 (:func:`common.maps.default_map`),
    16 Sensors, method ``tde`` with l = 2, start and goal by
    :func:`sim.pairs.draw_start_goal` (episode 0 of ``seed``), the Sensors' starts by
    :func:`common.methods.draw_sensor_starts` near the start (stream ``[seed, 0]``).
    ``64x64``: the default map, 3 Sensors, the paper's start (6, 29) and goal (43, 25),
    the same method and Sensor-start rule.
    """
    import numpy as np

    from common.maps import default_map
    from common.methods import draw_sensor_starts, method
    from common.params import Params
    from sim.pairs import draw_start_goal

    grid = default_map(cfg.size)
    params = Params().replace(ell=cfg.ell)
    if not cfg.paper_pair:
        start, goal = draw_start_goal(grid, seed, 0, eps=params.eps,
                                      connectivity=params.connectivity)
        params = params.replace(start=start, goal=goal)
    starts = draw_sensor_starts(np.random.default_rng([seed, 0]), cfg.sensors, grid.shape,
                                params.sensor_view, params.start)
    return grid, params, method("tde"), starts


def timed_rounds(grid, params, meth, sensor_starts, rounds: int, *, progress: str = ""
                 ) -> tuple[list[float], list[float], Any]:
    """Per round t = 0 .. ``rounds`` - 1 (or to the episode's end): the Actor's seconds
    (plan + close_round) and Sensor 1's (its poll: sense, encode, publish, move), and the
    Actor. The rounds are :func:`sim.episode.run_episode`'s (:func:`actor.rounds.run_rounds`), timed
    with ``time.perf_counter``: the Actor's :meth:`actor.node.ActorLogic.plan` (decode of
    everything received, Eq. (decod_paper); the path, Eq. (path); h_t, W_t, R_t and every
    Sensor's action, Algorithm 1) and :meth:`~actor.node.ActorLogic.close_round`;
    Sensor 1's :meth:`sensor.node.SensorNode.poll` (sense, W_t, Eq. (encoder) over the
    codebook with its decodes, publish, move)."""
    from bench.scale_rounds import run_timed

    return run_timed(grid, params, meth, sensor_starts, rounds, progress=progress)


def measure(cfg: Config, seed: int, rounds: int, progress: bool = True) -> dict[str, Any]:
    """One configuration's figures (run it in a fresh process for its own peak RSS).

    ``round_s`` is the sum of the Actor's and Sensor 1's seconds of a round; the medians
    are over the first ``rounds`` rounds (Sensors are active for t = 0..T).
    """
    grid, params, meth, starts = setup(cfg, seed)
    actor_s, sensor_s, _ = timed_rounds(grid, params, meth, starts, rounds,
                                        progress=cfg.name if progress else "")
    total = [a + s for a, s in zip(actor_s, sensor_s, strict=True)]
    return {
        "map": list(grid.shape),
        "sensors": cfg.sensors,
        "ell": cfg.ell,
        "start": list(params.start),
        "goal": list(params.goal),
        "rounds": len(total),
        "round_s_median": statistics.median(total),
        "actor_s_median": statistics.median(actor_s),
        "sensor_s_median": statistics.median(sensor_s),
        "round_s_max": max(total),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def measure_in_subprocess(cfg: Config, seed: int, rounds: int) -> dict[str, Any]:
    """:func:`measure` in its own spawned process (its own peak RSS, a clean start)."""
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=1, mp_context=ctx) as pool:
        return pool.submit(measure, cfg, seed, rounds).result()


def run(args: argparse.Namespace) -> int:
    out: dict[str, Any] = {}
    for cfg in CONFIGS:
        print(f"{cfg.name}: {cfg.sensors} Sensors, l = {cfg.ell}, {args.rounds} rounds ...",
              file=sys.stderr, flush=True)
        out[cfg.name] = measure_in_subprocess(cfg, args.seed, args.rounds)
    big = out[CONFIGS[0].name]
    out["target_round_s"] = TARGET_S
    out["round_to_target"] = big["round_s_median"] / TARGET_S
    if args.json:
        print(json.dumps(out))
        return 0
    for cfg in CONFIGS:
        r = out[cfg.name]
        print(f"{cfg.name}, {r['sensors']} Sensors (l = {r['ell']}, start {tuple(r['start'])}, "
              f"goal {tuple(r['goal'])}): round median {r['round_s_median']:.3f} s "
              f"(Actor {r['actor_s_median']:.3f} s + Sensor 1 {r['sensor_s_median']:.3f} s; "
              f"max {r['round_s_max']:.3f} s) over {r['rounds']} rounds, "
              f"peak RSS {r['peak_rss_mb']:.0f} MB")
    print(f"256 x 256 / 16 Sensors: {big['round_s_median']:.3f} s per round = "
          f"{out['round_to_target']:.2f}x the target (<= {TARGET_S:g} s)")
    return 0

"""``tde bench episode``: wall time of one Scenario-1 episode and the projected full reproduction.

On the default map: the median of ``--repeats`` Scenario-1 episodes (l = 10), each also
run with ``encoder_prune = false`` side by side (the two must be identical), one episode of
every other variant of Tables 1 and 2, and from them the projected time of the whole
reproduction and of its time inside Clarabel (:func:`run`). ``--tolerances``
(:func:`tolerance_sweep`) and ``--profile`` (:func:`profile_shares`) show where the time
goes. Measured figures: ``README.md``, "Benchmarks".
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import statistics
import sys
import time

from common.cli.argtypes import nonneg_int, pos_int
from common.decoding import CLARABEL_SETTINGS, solver_clock
from common.grid import Cell, GridMap
from common.maps import default_map
from common.methods import method
from common.params import Params
from common.world import episode_starts
from sim.episode import run_episode
from sim.experiments import SCENARIOS, Variant


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--repeats", type=pos_int, default=3, help="Scenario-1 episodes timed (median)")
    p.add_argument("--sims", type=pos_int, default=100, help="episodes per column projected")
    p.add_argument("--workers", type=pos_int, default=2, help="workers assumed by the projection")
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--no-profile", dest="profile", action="store_false",
                   help="skip the profiled episode (where the time goes)")
    p.add_argument("--tolerances", action="store_true",
                   help="also solve one Greedy episode's Clarabel problems again at looser "
                        "tolerances, side by side")


#: (label, Clarabel settings) of ``--tolerances``: the decoder's, Clarabel's default, looser
TOLERANCES: tuple[tuple[str, dict[str, object] | None], ...] = (
    ("decoder 1e-10", CLARABEL_SETTINGS),
    ("Clarabel default 1e-8", None),
    ("1e-6", {"tol_gap_abs": 1e-6, "tol_gap_rel": 1e-6, "tol_feas": 1e-6}),
)


def tolerance_sweep(grid: GridMap, params: Params, variant: Variant,
                    starts: list[Cell]) -> dict[str, dict[str, float]]:
    """Time inside Clarabel for the problems of one episode, solved again at each of
    :data:`TOLERANCES` in turn (the same problems, one after the other).

    ``--tolerances`` runs it on one Greedy episode: the decoder's tolerances, Clarabel's
    default and 1e-6 side by side, how much a looser solver could save.
    """
    with solver_clock(record=True) as rec:
        timed_episode(grid, params, variant, "", starts)
    out = {}
    for label, settings in TOLERANCES:
        with solver_clock() as clock:
            for problem in rec.problems or ():
                problem.solve(settings)
        out[label] = {"problems": clock.calls, "clarabel_s": clock.clarabel_s,
                      "iterations": clock.iterations}
    return out


#: (label, file suffix, function name) of the parts ``--profile`` reports
PARTS = (
    ("encoder", "sensor/encoder.py", "choose"),
    ("actor_decode", "actor/node.py", "estimate"),
    ("planner", "actor/planner.py", "plan_path"),
    ("action_selection", "common/action_selector.py", "sensor_action_selector"),
    ("clarabel", "common/decoding/solver.py", "solve_conic"),
)


def timed_episode(grid: GridMap, params: Params, variant: Variant, direction: str,
                  starts: list[Cell]) -> tuple[float, dict, float]:
    """One episode of ``variant`` (its ``ell`` and method; ``direction`` of a square route,
    "" for the default "cw") from the Sensor ``starts``: (wall seconds, the episode's
    summary, seconds inside Clarabel's calls, :func:`common.decoding.solver_clock`)."""
    with solver_clock() as clock:
        t0 = time.perf_counter()
        r = run_episode(grid, params.replace(ell=variant.ell),
                        method(variant.method, direction=direction or "cw"), starts)
        dt = time.perf_counter() - t0
    return dt, r.summary(), clock.clarabel_s


def profile_shares(grid, params, variant, starts) -> dict[str, float]:
    """Share of one profiled episode's time spent in each of :data:`PARTS`.

    ``--profile`` (on by default) runs the first Scenario-1 episode once more under
    cProfile: the encoder (with its decodes), the Actor's decode, its planner, the Sensor
    action selection, and Clarabel (every decode's solver calls, inside the first two).
    cProfile slows Python code more than the solver, so the shares are indicative.
    """
    prof = cProfile.Profile()
    prof.enable()
    timed_episode(grid, params, variant, "", starts)
    prof.disable()
    stats = pstats.Stats(prof).stats  # (file, line, name) -> (cc, nc, tt, ct, callers)
    total = max(ct for (_, _, name), (_, _, _, ct, _) in stats.items() if name == "run_episode")
    shares = {}
    for label, suffix, func in PARTS:
        shares[label] = sum(ct for (file, _, name), (_, _, _, ct, _) in stats.items()
                            if name == func and file.replace("\\", "/").endswith(suffix)) / total
    return shares


def run(args: argparse.Namespace) -> int:
    """Time the episodes and print the figures (one JSON object with ``--json``).

    The median wall time of a Scenario-1 episode (3 Sensors, l = 10, the encoder's exact
    search over the 10 templates, quantised payloads) over ``--repeats`` seeded episodes,
    each also run with ``encoder_prune = false`` (every candidate decoded), alternating with
    the pruned run; the results must be identical, and ``prune_speedup`` is their ratio,
    measured side by side. One episode of every other variant of Tables 1 and 2. The
    projection of the whole reproduction (``--sims`` episodes of each column, AS and FI in
    both square directions) divides the summed episode times by ``--workers`` (the pool
    has no other overhead worth counting at this scale). ``projected_clarabel_s`` is the
    same projection of the time inside Clarabel's own calls
    (:func:`common.decoding.solver_clock`: constructor and solve, not the adapter's Python):
    as long as the decoder solves the same problems with Clarabel, no speed-up of the
    Python side can go below it.
    """
    grid, params = default_map(), Params()
    s1 = SCENARIOS["scenario1"]
    l10 = next(v for v in s1.variants if v.label == "l = 10")
    times, exhaustive, inside = _scenario1_times(grid, params, l10, args.seed, args.repeats)
    per_variant, per_variant_solver = _variant_times(grid, params, l10, args.seed,
                                                     statistics.median(times),
                                                     statistics.median(inside))
    projected = args.sims * sum(per_variant.values()) / args.workers
    solver_floor = args.sims * sum(per_variant_solver.values()) / args.workers
    shares = None
    if args.profile:
        shares = profile_shares(grid, params, l10,
                                episode_starts(args.seed, 0, s1.n_sensors, grid, params))
    sweep = None
    if args.tolerances:
        greedy = next(v for v in s1.variants if v.label == "Greedy")
        sweep = tolerance_sweep(grid, params, greedy,
                                episode_starts(args.seed, 0, s1.n_sensors, grid, params))
    out = {
        "episode_s_median": statistics.median(times),
        "episode_s_all": times,
        "episode_s_median_no_prune": statistics.median(exhaustive),
        "prune_speedup": statistics.median(e / p for e, p in zip(exhaustive, times, strict=True)),
        "per_variant_episode_s": per_variant,
        "projected_full_reproduction_s": projected,
        "per_variant_clarabel_s": per_variant_solver,
        "projected_clarabel_s": solver_floor,
        "sims": args.sims,
        "workers": args.workers,
        "profile_shares": shares,
        "tolerances": sweep,
    }
    if args.json:
        print(json.dumps(out))
    else:
        _print_figures(out, len(times))
    return 0


def _scenario1_times(grid: GridMap, params: Params, l10: Variant, seed: int,
                     repeats: int) -> tuple[list[float], list[float], list[float]]:
    """``repeats`` seeded Scenario-1 episodes of ``l10``, each run pruned and with
    ``encoder_prune = false`` side by side: (wall seconds pruned, wall seconds with every
    candidate decoded, seconds inside Clarabel pruned), one entry per episode. Raises
    RuntimeError if the two runs of an episode differ."""
    n_sensors = SCENARIOS["scenario1"].n_sensors
    times, exhaustive, inside = [], [], []
    for i in range(repeats):
        starts = episode_starts(seed, i, n_sensors, grid, params)
        dt, pruned, solver_s = timed_episode(grid, params, l10, "", starts)
        dt_all, full, _ = timed_episode(grid, params.replace(encoder_prune=False), l10, "",
                                        starts)
        if pruned != full:
            raise RuntimeError(f"episode {i}: the pruned encoder changed the result")
        times.append(dt)
        exhaustive.append(dt_all)
        inside.append(solver_s)
        print(f"scenario1 l=10 episode {i + 1}/{repeats}: {dt:.2f} s, {solver_s:.2f} s "
              f"in Clarabel (every candidate decoded: {dt_all:.2f} s)", file=sys.stderr)
    return times, exhaustive, inside


def _variant_times(grid: GridMap, params: Params, l10: Variant, seed: int, l10_s: float,
                   l10_clarabel_s: float) -> tuple[dict[str, float], dict[str, float]]:
    """Wall seconds and seconds inside Clarabel of one episode (summed over its square
    directions) of every variant of Tables 1 and 2, by ``"scenario/label"``; ``l10``
    takes the medians already measured (``l10_s``, ``l10_clarabel_s``)."""
    per_variant: dict[str, float] = {}
    per_variant_solver: dict[str, float] = {}
    for scenario in SCENARIOS.values():
        starts = episode_starts(seed, 0, scenario.n_sensors, grid, params)
        for v in scenario.variants:
            key = f"{scenario.name}/{v.label}"
            if v is l10:
                per_variant[key] = l10_s
                per_variant_solver[key] = l10_clarabel_s
                continue
            runs = [timed_episode(grid, params, v, d, starts) for d in v.directions]
            per_variant[key] = sum(r[0] for r in runs)
            per_variant_solver[key] = sum(r[2] for r in runs)
            print(f"{scenario.name} {v.label}: {per_variant[key]:.2f} s, "
                  f"{per_variant_solver[key]:.2f} s in Clarabel", file=sys.stderr)
    return per_variant, per_variant_solver


def _print_figures(out: dict, n_episodes: int) -> None:
    """The text form of :func:`run`'s figures (``out``: its JSON object; seconds)."""
    sims, workers = out["sims"], out["workers"]
    projected, solver_floor = out["projected_full_reproduction_s"], out["projected_clarabel_s"]
    shares, sweep = out["profile_shares"], out["tolerances"]
    print(f"Scenario-1 episode (3 Sensors, l = 10): median {out['episode_s_median']:.2f} s "
          f"over {n_episodes}; every candidate decoded: "
          f"{out['episode_s_median_no_prune']:.2f} s ({out['prune_speedup']:.2f}x)")
    print(f"projected Table 1 + Table 2 ({sims} episodes per column, "
          f"{workers} workers): {projected / 60:.1f} min, of which "
          f"{solver_floor / 60:.1f} min inside Clarabel's own calls (with Clarabel and "
          f"these solves, a faster Python side cannot go below it)")
    if shares:
        print("where a profiled l = 10 episode spends its time: " + ", ".join(
            f"{k.replace('_', ' ')} {100 * v:.0f} %" for k, v in shares.items())
            + " (Clarabel is inside the encoder and the Actor decode)")
    if sweep:
        ours = sweep[TOLERANCES[0][0]]["clarabel_s"]
        print("one Greedy episode's Clarabel problems solved again: " + ", ".join(
            f"{label} {r['clarabel_s']:.2f} s ({ours / r['clarabel_s']:.2f}x, "
            f"{r['iterations']} iterations)" for label, r in sweep.items()))

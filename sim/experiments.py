"""The paper's experiments: Scenario 1 (Table 1) and Scenario 2 (Table 2), and ``realmap``.

Scenario 1: 3 Sensors; Greedy and task-driven exploration with l = 1, 2, 10. Scenario 2:
1 Sensor; single-Sensor task-driven exploration (l = 1, own action selection, no
variance), predefined-path AS and FI (each the mean of both square directions). ``realmap``
(a user's map): Scenario 1's methods and the single Sensor, see :data:`SCENARIOS`. Episode
``i``'s Sensor starts come from ``numpy.random.default_rng([seed, i])``
(:func:`common.world.episode_starts`), so no result depends on the workers (spawned, never forked).
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import signal
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from actor.planner import plan_path
from common.codebook import Codebook, default_codebook
from common.errors import UserError
from common.grid import GridMap
from common.methods import method
from common.params import Params
from common.world import episode_starts
from sim.episode import run_episode
from sim.metrics import bit_ratios, bits_reference, cost_ratios, mean_ci95


@dataclass(frozen=True)
class Variant:
    """One column of a results table."""

    label: str
    method: str
    ell: int = 1
    directions: tuple[str, ...] = ("",)
    n_sensors: int | None = None  # None: the scenario's; fewer take the first starts


@dataclass(frozen=True)
class Scenario:
    name: str
    n_sensors: int
    variants: tuple[Variant, ...]


#: The tables' columns. ``realmap`` (for a user's map, docs/results.md): Scenario 1's methods
#: with 3 Sensors and single-Sensor task-driven exploration (the first of the 3 starts),
#: usually run with ``pairs=True`` (:func:`run_scenario`).
SCENARIOS = {
    "scenario1": Scenario("scenario1", 3, (
        Variant("Greedy", "greedy", 1),
        Variant("l = 1", "tde", 1),
        Variant("l = 2", "tde", 2),
        Variant("l = 10", "tde", 10),
    )),
    "scenario2": Scenario("scenario2", 1, (
        Variant("Task-Driven Exploration", "tde-single", 1),
        Variant("Predefined path AS", "as", 1, ("cw", "ccw")),
        Variant("Predefined path FI", "fi", 1, ("cw", "ccw")),
    )),
    "realmap": Scenario("realmap", 3, (
        Variant("Greedy", "greedy", 1),
        Variant("l = 1", "tde", 1),
        Variant("l = 2", "tde", 2),
        Variant("l = 10", "tde", 10),
        Variant("Task-Driven Exploration (1 Sensor)", "tde-single", 1, n_sensors=1),
    )),
}


#: Runs ``fn(shared, task)`` for every task somewhere, calling ``on_result(index, result)``
#: as each ends (sim.cluster.DaskExecutor); the order does not matter (merge_directions).
Executor = Callable[[Callable, Sequence[tuple], tuple, Callable[[int, dict], None]], None]

_WORKER: dict = {}


def _init_worker(values: np.ndarray, source: str, params: Params) -> None:
    _WORKER["grid"] = GridMap(values, source=source)
    _WORKER["params"] = params


def _init_pool_worker(values: np.ndarray, source: str, params: Params) -> None:
    """A pool worker leaves Ctrl-C to the parent, which stops the pool (no worker tracebacks)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _init_worker(values, source, params)


def _run_task(task: tuple) -> dict:
    return _run_one(_WORKER["grid"], _WORKER["params"], task)


def shared_data(grid: GridMap, params: Params) -> tuple:
    """What every task of an executor shares, sent to its workers once (sim.cluster)."""
    return (np.asarray(grid.values), grid.source, params, default_codebook())


def run_shared_task(shared: tuple, task: tuple) -> dict:
    """One episode run on an executor's worker (sim.cluster); ``shared``:
    :func:`shared_data`."""
    values, source, params, codebook = shared
    return _run_one(GridMap(values, source=source), params, task, codebook)


def _run_one(grid: GridMap, params: Params, task: tuple, codebook: Codebook | None = None
             ) -> dict:
    variant, direction, i, starts, pair, diagnose = task
    if pair is not None:
        params = params.replace(start=pair[0], goal=pair[1])
    if variant.n_sensors is not None:
        starts = starts[: variant.n_sensors]
    res = run_episode(grid, params.replace(ell=variant.ell),
                      method(variant.method, direction=direction or "cw"), starts,
                      codebook=codebook, diagnose=diagnose)
    row = {
        "method": variant.label, "direction": direction, "sim": i,
        "reached_goal": res.reached_goal, "cost": res.cost, "steps": res.steps,
        "path_length": len(res.actor_path), "bits": res.bits_total,
        "bits_per_sensor": res.bits_total / max(1, len(starts)),
        "starts": ";".join(f"{r},{c}" for r, c in starts),
    }
    if pair is not None:  # only then: the fixed-pair CSVs keep their columns
        row.update(start=f"{pair[0][0]},{pair[0][1]}", goal=f"{pair[1][0]},{pair[1][1]}")
    if diagnose:  # taken out of the row by _map (it is no CSV column)
        d = res.diagnosis_summary(None, codebook or default_codebook())
        d["templates"] = {sid: {"counts": v["counts"]} for sid, v in d["templates"].items()}
        row["diagnosis"] = {k: v for k, v in d.items() if k != "rounds"}
    return row


def run_scenario(
    scenario: Scenario,
    grid: GridMap,
    params: Params,
    *,
    sims: int,
    seed: int,
    workers: int = 1,
    progress: Callable[[int, int], None] | None = None,
    on_run: Callable[[dict], None] | None = None,
    pairs: bool = False,
    diagnoses: list[dict] | None = None,
    executor: Executor | None = None,
    done: Sequence[dict] = (),
) -> tuple[list[dict], dict]:
    """Run every variant on ``sims`` episodes; returns (per-episode rows, summary).
    ``on_run`` gets each episode run's raw row as it ends (one per square direction).
    ``pairs``: each episode draws its own start and goal (:mod:`sim.pairs`).
    ``diagnoses``: a list that gets each run's diagnosis (actor.diagnosis, without the
    per-round lists), keyed by method, direction and sim. ``executor``: where the runs go
    instead of the local pool (sim.cluster.DaskExecutor); the results are the same.
    ``done``: runs already finished (``--resume``, sim/resume.py), not run again."""
    if pairs:
        return _run_pairs(scenario, grid, params, sims=sims, seed=seed, workers=workers,
                          progress=progress, on_run=on_run, diagnoses=diagnoses,
                          executor=executor, done=done)
    uninformed = run_episode(grid, params, method("uninformed"))
    c_max = uninformed.cost
    if not c_max > 0:  # before the episodes: r_cost = C / C_max would be undefined
        raise UserError(f"C_max, the Uninformed cost, is {c_max:g}: r_cost (Eq. time_ratio) "
                        "is undefined; the Uninformed path costs nothing (a = 0 on cells of "
                        "value 0?)")
    c_opt = full_knowledge_cost(grid, params)
    tasks = scenario_tasks(scenario, grid, params, sims=sims, seed=seed,
                           diagnose=diagnoses is not None)
    raw = _map(tasks, grid, params, workers, progress, on_run, diagnoses, executor, done)
    rows = merge_directions(raw, scenario, sims)
    return rows, summarise(rows, scenario, c_max, uninformed.reached_goal, c_opt=c_opt)


def scenario_tasks(scenario: Scenario, grid: GridMap, params: Params, *, sims: int, seed: int,
                   diagnose: bool = False) -> list[tuple]:
    """The episode runs of a fixed-pair scenario, one task each (:func:`run_shared_task`)."""
    tasks = []
    for i in range(sims):
        starts = episode_starts(seed, i, scenario.n_sensors, grid, params)
        for v in scenario.variants:
            tasks.extend((v, d, i, starts, None, diagnose) for d in v.directions)
    return tasks


UNINFORMED = Variant("Uninformed", "uninformed")


def _run_pairs(scenario: Scenario, grid: GridMap, params: Params, *, sims: int, seed: int,
               workers: int, progress, on_run, diagnoses: list[dict] | None = None,
               executor: Executor | None = None, done: Sequence[dict] = ()
               ) -> tuple[list[dict], dict]:
    """:func:`run_scenario` with a start and goal per episode (sim.pairs): every episode
    has its own Uninformed run, C_max(i), and best path, C_opt(i); r_cost averages
    C(i) / C_max(i) (Eq. (time_ratio) with the episode's own C_max)."""
    from sim.pairs import draw_start_goal

    tasks, c_opt = [], {}
    for i in range(sims):
        pair = draw_start_goal(grid, seed, i, eps=params.eps, connectivity=params.connectivity)
        here = params.replace(start=pair[0], goal=pair[1])
        c_opt[i] = full_knowledge_cost(grid, here)
        starts = episode_starts(seed, i, scenario.n_sensors, grid, here)
        tasks.append((UNINFORMED, "", i, [], pair, False))
        for v in scenario.variants:
            tasks.extend((v, d, i, starts, pair, diagnoses is not None) for d in v.directions)
    raw = _map(tasks, grid, params, workers, progress, on_run, diagnoses, executor, done)
    base = {r["sim"]: r for r in raw if r["method"] == UNINFORMED.label}
    bad = [i for i, r in sorted(base.items()) if not r["cost"] > 0]
    if bad:
        raise UserError(f"C_max, the Uninformed cost, is 0 in episodes {bad}: r_cost "
                        "(Eq. time_ratio) is undefined there (a = 0 on cells of value 0?)")
    rows = merge_directions([r for r in raw if r["method"] != UNINFORMED.label],
                             scenario, sims)
    for row in rows:
        u = base[row["sim"]]
        row.update(c_max=u["cost"], uninformed_steps=u["steps"], c_opt=c_opt[row["sim"]])
    summary = summarise(rows, scenario, float("nan"),
                        all(u["reached_goal"] for u in base.values()))
    floors = [c_opt[i] / base[i]["cost"] for i in range(sims)]
    summary.update(pairs="random", c_max=None, c_opt=None,
                   r_cost_floor=float(np.mean(floors)),
                   r_cost_floor_ci95=mean_ci95(floors)[1],
                   uninformed_steps=float(np.mean([base[i]["steps"] for i in range(sims)])))
    return rows, summary


def full_knowledge_cost(grid: GridMap, params: Params) -> float:
    """C_opt: the Eq. (cell_cost) sum of the best Eq. (path) on the *true* map, start
    included (as C is; a wall is crossed at N (eps + a) per cell, as the Actor would pay).
    No method can cost less, so ``C_opt / C_max`` is the floor of r_cost, Eq. (time_ratio)."""
    best = plan_path(grid.values, params.start, params.goal, a=params.a, eps=params.eps,
                     connectivity=params.connectivity)
    return float(best.cost)


def _map(tasks, grid, params, workers, progress, on_run=None, diagnoses=None,
         executor=None, done: Sequence[dict] = ()) -> list[dict]:
    """Every task's row (any order); those of ``done`` (finished runs, sim/resume.py) are
    taken as they are and not run again."""
    out: list[dict] = list(done)
    kept = {(r["method"], r["direction"], r["sim"]) for r in done}
    total = len(tasks)
    tasks = [t for t in tasks if (t[0].label, t[1], t[2]) not in kept]

    def take(row: dict) -> None:
        out.append(_take_diagnosis(row, diagnoses))
        if on_run:
            on_run(row)
        if progress:
            progress(len(out), total)

    if not tasks:
        return out
    if executor is not None:
        executor(run_shared_task, tasks, shared_data(grid, params), lambda _k, row: take(row))
        return out
    workers = min(workers, len(tasks))  # no idle processes
    if workers <= 1:
        _init_worker(grid.values, grid.source, params)
        for task in tasks:
            take(_run_task(task))
        return out
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(workers, initializer=_init_pool_worker,
                  initargs=(np.asarray(grid.values), grid.source, params)) as pool:
        for row in pool.imap_unordered(_run_task, tasks):
            take(row)
    return out


@contextlib.contextmanager
def sigterm_interrupts(*, once: bool = True) -> Iterator[None]:
    """SIGTERM raises KeyboardInterrupt meanwhile: ``tde experiment`` stops as on Ctrl-C,
    its pool's workers terminated. ``once``: a second SIGTERM during the clean-up is
    ignored (else it interrupts again). Outside the main thread SIGTERM is left alone."""
    def interrupt(*_: object) -> None:
        if once:
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
        raise KeyboardInterrupt

    try:
        saved = signal.signal(signal.SIGTERM, interrupt)
    except ValueError:  # not the main thread: leave SIGTERM alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, saved)


def _take_diagnosis(row: dict, diagnoses: list[dict] | None) -> dict:
    d = row.pop("diagnosis", None)
    if d is not None and diagnoses is not None:
        diagnoses.append({"method": row["method"], "direction": row["direction"],
                          "sim": row["sim"], **d})
    return row


def merge_directions(raw: list[dict], scenario: Scenario, sims: int) -> list[dict]:
    """One row per (variant, episode); two-direction variants are averaged (AS, FI)."""
    by_key: dict[tuple[str, int], list[dict]] = {}
    for row in raw:
        by_key.setdefault((row["method"], row["sim"]), []).append(row)
    rows = []
    for v in scenario.variants:
        for i in range(sims):
            parts = sorted(by_key[(v.label, i)], key=lambda r: r["direction"])
            row = dict(parts[0])
            row["direction"] = "+".join(p["direction"] for p in parts if p["direction"])
            if len(parts) > 1:  # a mean of counts is a float; one run keeps its integers
                for k in ("cost", "steps", "path_length", "bits", "bits_per_sensor"):
                    row[k] = float(np.mean([p[k] for p in parts]))
            row["reached_goal"] = all(p["reached_goal"] for p in parts)
            rows.append(row)
    return rows


def summarise(rows: Sequence[dict], scenario: Scenario, c_max: float,
              uninformed_ok: bool = True, *, c_opt: float | None = None) -> dict:
    """Per-variant r_cost, r_bits (with CI), success rate, path length, steps, bits; with
    ``c_opt`` (:func:`full_knowledge_cost`) also ``r_cost_floor = C_opt / C_max``."""
    labels = [v.label for v in scenario.variants]
    per = {lab: [r for r in rows if r["method"] == lab] for lab in labels}
    bits = {lab: [r["bits"] for r in per[lab]] for lab in labels}
    ratios = bit_ratios(bits)
    methods = {}
    for lab in labels:
        c_maxes = [r["c_max"] for r in per[lab]] if "c_max" in rows[0] else c_max
        rc = cost_ratios([r["cost"] for r in per[lab]], c_maxes)
        for r, c, b in zip(per[lab], rc, ratios[lab], strict=True):
            r["cost_ratio"], r["bits_ratio"] = float(c), float(b)
        r_cost, r_cost_ci = mean_ci95(rc)
        r_bits, r_bits_ci = mean_ci95(ratios[lab])
        methods[lab] = {
            "r_cost": r_cost, "r_cost_ci95": r_cost_ci,
            "r_bits": r_bits, "r_bits_ci95": r_bits_ci,
            "success_rate": float(np.mean([r["reached_goal"] for r in per[lab]])),
            "path_length": float(np.mean([r["path_length"] for r in per[lab]])),
            "steps": float(np.mean([r["steps"] for r in per[lab]])),
            "bits_per_sensor": float(np.mean([r["bits_per_sensor"] for r in per[lab]])),
            "cost": float(np.mean([r["cost"] for r in per[lab]])),
        }
    # c_max > 0 is checked by cost_ratios above (per episode: also by _run_pairs)
    has_floor = c_opt is not None and math.isfinite(c_opt) and math.isfinite(c_max)
    return {
        "scenario": scenario.name, "n_sensors": scenario.n_sensors, "sims": len(per[labels[0]]),
        "c_max": c_max, "uninformed_reached_goal": uninformed_ok,
        "c_opt": c_opt if has_floor else None,
        "r_cost_floor": c_opt / c_max if has_floor else None,
        "b_max_method": bits_reference(bits), "methods": methods,
    }


def markdown_table(summary: dict) -> str:
    """The summary laid out like the paper's Tables 1 and 2 (mean +- 95% CI half-width)."""
    labels = list(summary["methods"])
    m = summary["methods"]
    head = "| | " + " | ".join(labels) + " |"
    sep = "|---|" + "---|" * len(labels)
    lines = [head, sep]
    for key, name in (("r_cost", "r_cost"), ("r_bits", "r_bits")):
        cells = [f"{m[lab][key]:.2f} ± {m[lab][key + '_ci95']:.2f}" if summary["sims"] > 1
                 else f"{m[lab][key]:.2f} (one episode: no interval)" for lab in labels]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines.append("| success | " + " | ".join(f"{m[lab]['success_rate']:.0%}" for lab in labels)
                 + " |")
    if summary.get("r_cost_floor") is not None:
        lines += ["", f"r_cost floor (C_opt / C_max, the best path on the true map): "
                      f"{summary['r_cost_floor']:.2f}"]
    return "\n".join(lines) + "\n"

"""``tde sim`` (one episode) and ``tde experiment`` (the paper's tables)."""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

from common.cli.argtypes import cells, nonneg_int, pos_int, rounds
from common.errors import UserError
from common.grid import GridMap
from common.params import Params
from sim.cluster import ClusterError
from sim.mission_args import add_map_arguments, resolve_mission


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="run one in-process episode")
    add_map_arguments(p)
    from common.methods import METHOD_NAMES

    p.add_argument("--method", default="tde", choices=METHOD_NAMES)
    p.add_argument("--l", dest="ell", type=int, help="MDP neighbourhood radius l")
    p.add_argument("--sensors", type=int,
                   help="number of Sensors (default 3; 1 for tde-single, as, fi; "
                   "the number of --sensor-starts when given)")
    p.add_argument("--sensor-starts", type=cells, metavar="R,C;R,C",
                   help="Sensor start cells (default: drawn from --seed)")
    p.add_argument("--direction", choices=["cw", "ccw"], default="cw",
                   help="square direction for the predefined-path methods")
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument("--snapshot", type=rounds, default=[], metavar="T1,T2",
                   help="write Fig. 7-style snapshots at these rounds (needs --out)")
    p.add_argument("--out", type=Path, help="folder for summary.json and figures")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--record", type=Path, metavar="FILE.mcap",
                   help="also write the episode as MCAP (Foxglove opens it; tde replay reads "
                   "it back); needs pip install 'tde[record]' (docs/recording.md)")
    p.set_defaults(func=run_sim)

    e = sub.add_parser("experiment", help="run a scenario of the paper (Tables 1 and 2)")
    e.add_argument("scenario", choices=["scenario1", "scenario2", "realmap", "link-budget"])
    add_map_arguments(e)
    e.add_argument("--sims", type=pos_int, default=100, help="episodes (default 100)")
    e.add_argument("--workers", type=pos_int, default=2, help="worker processes (default 2)")
    from sim.cluster import cluster_address

    e.add_argument("--cluster", type=cluster_address, metavar="tcp://HOST:8786|local:N",
                   help="run the episodes on a Dask cluster (its scheduler's address; local:N: "
                   "N local Dask workers) instead of --workers; the same results; needs "
                   "pip install 'tde[cluster]' (docs/deployment.md)")
    e.add_argument("--seed", type=nonneg_int, default=0)
    e.add_argument("--out", type=Path, default=Path("runs/experiment"))
    e.add_argument("--resume", type=Path, metavar="DIR",
                   help="continue the interrupted experiment in DIR (its config.json and "
                   "runs.partial.csv; the same command, which must agree with config.json): "
                   "only the missing episode runs are run, the files are an uninterrupted "
                   "run's; DIR is the --out")
    e.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    e.add_argument("--pairs", choices=["fixed", "random"], default="fixed",
                   help="fixed: every episode uses --start/--goal (the paper's); random: "
                   "each episode draws its own free pair at least half the map apart "
                   "(sim.pairs), with its own Uninformed run")
    e.add_argument("--diagnose", action="store_true",
                   help="also write diagnosis.jsonl: per episode run, where the Actor was "
                   "misled (actor.diagnosis), the templates sent and one sentence")
    from sim.link_budget_cli import add_arguments as link_budget_arguments

    link_budget_arguments(e)
    e.set_defaults(func=run_experiment)


def run_sim(args: argparse.Namespace) -> int:
    from common.methods import method
    from common.world import episode_starts
    from sim.episode import run_episode

    grid, params = resolve_mission(args)
    if args.ell is not None:
        params = params.replace(ell=args.ell)
    m = method(args.method, direction=args.direction)
    n = _sensor_count(args)
    if args.snapshot and args.out is None:
        raise UserError("--snapshot writes figures: give --out DIR too")
    starts = args.sensor_starts or episode_starts(args.seed, 0, n, grid, params)
    for s in starts:
        from common.grid import window_fits

        if not window_fits(s, (params.sensor_view,) * 2, grid.shape):
            raise UserError(f"Sensor start {s} is too close to the map edge for a "
                            f"{params.sensor_view}x{params.sensor_view} view")
    if args.record:
        from actor.recording import check_record_path

        check_record_path(args.record)
    res = run_episode(grid, params, m, starts,
                      record=bool(args.snapshot or args.out or args.record), diagnose=True)
    base = run_episode(grid, params, method("uninformed"))
    from common.codebook import default_codebook

    summary = {**res.summary(), "uninformed_cost": base.cost,
               "cost_ratio": res.cost / base.cost if base.cost else None, "seed": args.seed,
               "map": grid.source, "start": list(params.start), "goal": list(params.goal),
               "ell": params.ell, "plan_on": params.plan_on,
               "diagnosis": res.diagnosis_summary((base.cost, base.steps), default_codebook())}
    if args.out:
        from common import figures

        figures.write_episode_outputs(args.out, grid, res, summary, args.snapshot)
        figures.diagnosis(grid.values, res, args.out / "diagnosis.png", eps=params.eps,
                          uninformed_path=base.actor_path)
    if args.record:
        from actor.recording import write_recording

        write_recording(args.record, grid, res, summary, snapshots=args.snapshot,
                        eps=params.eps, uninformed_path=base.actor_path)
    if args.json:
        print(json.dumps(summary))
    else:
        from actor.cli import episode_line

        print(episode_line(summary))
        print(summary["diagnosis"]["sentence"])
    return 0


def run_experiment(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from sim.cluster import executor_for
    from sim.experiments import SCENARIOS, run_scenario, sigterm_interrupts

    if args.scenario == "link-budget":
        from sim.link_budget_cli import run_link_budget_cmd

        return run_link_budget_cmd(args)
    if args.resume is not None:
        _check_resume_flags(args)
    grid, params = resolve_mission(args)
    scenario = SCENARIOS[args.scenario]
    tty = sys.stderr.isatty()
    # a run is one episode of one method (AS and FI: one per square direction)
    bar = tqdm(total=None, desc=args.scenario, unit="run", file=sys.stderr, disable=not tty)
    step = {"next": 0}

    def progress(done: int, total: int) -> None:
        bar.total = total
        bar.update(done - bar.n)
        if not tty and (done >= step["next"] or done == total):  # a log line every 5 %
            print(f"{args.scenario}: {done}/{total} episode runs", file=sys.stderr, flush=True)
            step["next"] = done + max(1, total // 20)

    out = args.out
    diagnoses: list[dict] | None = [] if args.diagnose else None
    done = _start_or_resume(args, grid, params)
    try:
        with (sigterm_interrupts(), executor_for(args.cluster) as executor,
              PartialRuns(out / "runs.partial.csv", done) as keep):
            try:
                rows, summary = run_scenario(
                    scenario, grid, params, sims=args.sims, seed=args.seed,
                    workers=args.workers, progress=progress, on_run=keep,
                    pairs=args.pairs == "random", diagnoses=diagnoses, executor=executor,
                    done=done)
            finally:
                bar.close()  # before PartialRuns says what it kept
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM: PartialRuns said it in one line
        return 130
    _write_outputs(args, out, grid, rows, summary, diagnoses)
    return 0


def _check_resume_flags(args: argparse.Namespace) -> None:
    """``--resume DIR``: DIR is the --out; refuse what a resume cannot give."""
    if args.scenario == "link-budget":
        raise UserError("--resume continues scenario1, scenario2 and realmap, not link-budget")
    if args.diagnose:
        raise UserError("--resume cannot --diagnose: the runs already done have no diagnosis "
                        "kept; run the experiment again with --diagnose instead")
    if not args.resume.is_dir():
        raise UserError(f"--resume {args.resume}: no such folder")
    args.out = args.resume


def _start_or_resume(args: argparse.Namespace, grid: GridMap, params: Params) -> list[dict]:
    """A new experiment writes config.json first (an interrupted one keeps it beside its
    runs.partial.csv); a resumed one checks it and returns the runs already done."""
    config = run_config(args, grid, params)
    if args.resume is None:
        (args.out / "config.json").write_text(json.dumps(config, indent=2) + "\n")
        return []
    from sim.resume import check_config, finished_runs

    check_config(args.resume, config)
    return finished_runs(args.resume)


def _write_outputs(args: argparse.Namespace, out: Path, grid: GridMap, rows: list[dict],
                   summary: dict, diagnoses: list[dict] | None) -> None:
    """An ended experiment's files (config.json is written at its start) and its table."""
    from common import figures
    from sim.experiments import markdown_table

    if diagnoses is not None:
        write_diagnoses(out / "diagnosis.jsonl", diagnoses, rows, summary)
    summary.update(seed=args.seed, map=grid.source)
    with (out / "episodes.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "table.md").write_text(markdown_table(summary))
    figures.ratio_bars(summary, out / "ratios.png")
    if args.json:
        print(json.dumps(summary))
    else:
        print(markdown_table(summary))
        print(f"wrote {out}/episodes.csv, summary.json, table.md, config.json, ratios.png")


def write_diagnoses(path: Path, diagnoses: list[dict], rows: list[dict], summary: dict) -> None:
    """One JSON line per episode run, sorted, its sentence against the episode's Uninformed
    cost (actor.diagnosis.explain)."""
    from actor.diagnosis import explain

    ref = {(r["method"], r["sim"]): r for r in rows}
    with path.open("w") as f:
        for d in sorted(diagnoses, key=lambda d: (d["method"], d["sim"], d["direction"])):
            row = ref.get((d["method"], d["sim"]), {})
            c_max = row.get("c_max", summary.get("c_max"))
            steps_u = row.get("uninformed_steps")
            if c_max and steps_u is not None:
                d["sentence"] = explain(d, cost=row["cost"], steps=row["steps"],
                                        uninformed=(c_max, int(steps_u)))
            f.write(json.dumps(d) + "\n")


class PartialRuns:
    """Every finished episode run appended to ``path`` at once (one CSV row each), so an
    interrupted experiment keeps them (``done``: those of a resumed one, first); removed
    once the experiment ends, or if it failed before any run finished."""

    def __init__(self, path: Path, done: list[dict] | None = None) -> None:
        self.path, self.count = path, 0
        self._writer: csv.DictWriter | None = None
        self.done = done or []

    def __enter__(self) -> PartialRuns:
        self._file = self.path.open("w", newline="")
        for row in self.done:  # a resumed experiment's: written back as they were read
            self(row)
        return self

    def __call__(self, row: dict) -> None:
        if self._writer is None:
            self._writer = csv.DictWriter(self._file, fieldnames=list(row))
            self._writer.writeheader()
        self._writer.writerow(row)
        self._file.flush()
        self.count += 1

    def __exit__(self, kind, exc, tb) -> None:
        self._file.close()
        if kind is None or not self.count:
            self.path.unlink()
        if kind is None:
            return
        if issubclass(kind, (KeyboardInterrupt, ClusterError)) and self.count:
            # Ctrl-C, SIGTERM, a lost scheduler: one line
            print(f"interrupted: the {self.count} finished episode runs are in {self.path}",
                  file=sys.stderr)
        elif issubclass(kind, KeyboardInterrupt):
            print("interrupted: no episode run had finished", file=sys.stderr)


def run_config(args: argparse.Namespace, grid: GridMap, params: Params) -> dict:
    """What reproduces an experiment: the command line, the map, every parameter."""
    from dataclasses import asdict
    from importlib.metadata import PackageNotFoundError, version

    try:
        tde_version = version("tde")
    except PackageNotFoundError:
        tde_version = None
    return {"command": ["tde", *getattr(args, "argv", sys.argv[1:])],
            "scenario": args.scenario, "sims": args.sims, "seed": args.seed,
            "workers": args.workers, "map": grid.source,
            "map_shape": list(grid.shape), "params": asdict(params), "tde_version": tde_version,
            **({"cluster": args.cluster} if getattr(args, "cluster", None) else {})}


def _sensor_count(args: argparse.Namespace) -> int:
    """The number of Sensors: none for Uninformed, one for the single-Sensor methods, else
    ``--sensors`` (default 3); ``--sensor-starts`` must agree with it."""
    from common.mission import SINGLE_SENSOR_METHODS

    single = args.method in SINGLE_SENSOR_METHODS
    given = len(args.sensor_starts) if args.sensor_starts else None
    if args.method == "uninformed":
        if given or args.sensors:
            raise UserError("--method uninformed has no Sensors: drop --sensors/--sensor-starts")
        return 0
    n = args.sensors if args.sensors is not None else given or (1 if single else 3)
    if single and n != 1:
        raise UserError(f"--method {args.method} has one Sensor, got {n}")
    if given is not None and given != n:
        raise UserError(f"--sensors {n} but {given} --sensor-starts")
    if not 0 <= n <= 255:
        raise UserError(f"--sensors must lie in 0..255, got {n}")
    return n


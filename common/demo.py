"""``tde demo``: the project's main job (see README).

Runs one task-driven exploration episode on the built-in default map (3
Sensors, l = 10, seed 0) beside the Uninformed baseline, prints the summary
and writes the figures (Fig. 7-style snapshots, decoded and uncertainty maps)
to ``--out`` (default ``runs/demo``).
"""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the main job on the built-in default map")
    p.add_argument("--out", type=Path, default=Path("runs/demo"))
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sim.cli import build_sim_args, run_sim

    ns = build_sim_args(
        [
            "--method",
            "tde",
            "--l",
            "10",
            "--sensors",
            "3",
            "--seed",
            str(args.seed),
            "--snapshot",
            "8,30,61",
            "--out",
            str(args.out),
        ]
    )
    rc = run_sim(ns)
    print(f"figures and summary.json in {args.out}/")
    return rc

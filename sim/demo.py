"""``tde demo``: the project's main job (see README).

Launches the whole mission on this machine as separate processes: the Actor
and 3 Sensors as Zenoh peers on loopback (free ports chosen at run time), on
the built-in default map, task-driven exploration with l = 10 and seed 0. It
prints the same summary as ``tde sim`` (the cost against Uninformed, ``cost_ratio``, and
``bits_total``) and writes the run's figures (Fig. 7-style snapshots at t = 8, 30, 61 and
at the episode's end, with the whole route and the goal; the decoded and uncertainty
maps) and logs to ``--out`` (default ``runs/demo``). It needs only tde's run-time
dependencies (``make demo`` installs nothing else).
"""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the main job: a distributed mission on the default map")
    p.add_argument("--out", type=Path, default=Path("runs/demo"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--vehicles", action="store_true",
                   help="also fly one MAVLink vehicle per Sensor (lockstep)")
    p.add_argument("--view", nargs="?", const="127.0.0.1:8765", metavar="HOST:PORT",
                   help="watch it live in a browser (tde launch --view; default "
                   "127.0.0.1:8765)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sim.launch import add_arguments
    from sim.launch import run as launch

    parser = argparse.ArgumentParser(prog="tde launch")
    add_arguments(parser)
    argv = ["--sensors", "3", "--l", "10", "--seed", str(args.seed), "--out", str(args.out),
            "--snapshot", "8,30,61"]
    if args.vehicles:
        argv.append("--vehicles")
    if args.view is not None:
        argv += ["--view", args.view]
    return int(launch(parser.parse_args(argv)) or 0)

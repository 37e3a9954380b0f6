"""The ``tde`` command: one entry point, one subcommand per job (the top of the layering).

Each subcommand lives with the role it starts and exposes ``register(subparsers)``:
``tde sim`` / ``tde experiment`` (:mod:`sim.cli`), ``tde replay`` (:mod:`sim.replay_cli`),
``tde vehicle`` (:mod:`sim.vehicle.cli`), ``tde view`` (:mod:`sim.viewer.cli`),
``tde bench`` (:mod:`bench.cli`), ``tde demo`` (:mod:`sim.demo`) and the runtime's
``tde actor`` / ``tde sensor`` / ``tde launch`` (:mod:`sim.runtime_cli`: :mod:`actor.cli`,
:mod:`sensor.cli`, :mod:`sim.launch`). This file only wires them; the registering modules
import their heavy parts lazily, so that ``tde --help`` stays fast and a transport is
imported only by the commands that need it. Also runnable as ``python -m deploy.main``.
"""

from __future__ import annotations

import argparse
import sys

from common.cli.lifecycle import run_parsed


def build_parser() -> argparse.ArgumentParser:
    from bench import cli as bench_cli
    from sim import cli as sim_cli
    from sim import demo, replay_cli, runtime_cli
    from sim.vehicle import cli as vehicle_cli
    from sim.viewer import cli as viewer_cli

    parser = argparse.ArgumentParser(
        prog="tde",
        description="Task-driven exploration with map compression and sharing.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for module in (sim_cli, replay_cli, vehicle_cli, bench_cli, demo, runtime_cli, viewer_cli):
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    return run_parsed(build_parser(), argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

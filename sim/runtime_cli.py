"""``python -m sim.runtime_cli actor|sensor|launch ...``: the distributed runtime's commands only.

The same ``tde actor`` (:mod:`actor.cli`), ``tde sensor`` (:mod:`sensor.cli`) and ``tde
launch`` (:mod:`sim.launch`) as the ``tde`` entry point (:mod:`deploy.main`), without the
other commands: what ``tde launch`` starts its children with (light to import). Exit
status: as the command's (``docs/runtime.md``, "Commands").
"""

from __future__ import annotations

import argparse
import sys

from actor import cli as actor_cli
from common.cli.lifecycle import run_parsed
from sensor import cli as sensor_cli
from sim import launch


def register(sub: argparse._SubParsersAction) -> None:
    """``tde actor``, ``tde sensor`` and ``tde launch``, in that order."""
    actor_cli.register(sub)
    sensor_cli.register(sub)
    launch.register(sub)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="tde")
    register(parser.add_subparsers(dest="command", metavar="COMMAND", required=True))
    return run_parsed(parser, argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

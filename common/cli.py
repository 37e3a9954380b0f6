"""The ``tde`` command: one entry point, one subcommand per job.

Each subcommand lives in its own module that exposes ``register(subparsers)``;
this file only wires them, importing the heavy modules lazily so that
``tde --help`` stays fast and a transport is imported only by the commands
that need it.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from common.errors import TdeError

# (module, attribute) pairs; each ``register(subparsers)`` adds its subcommand(s).
_COMMANDS: list[str] = [
    "sim.cli",
    "sim.vehicle.cli",
    "bench.cli",
    "common.demo",
    "common.runtime_cli",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tde",
        description="Task-driven exploration with map compression and sharing.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in _COMMANDS:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    return run_parsed(build_parser(), argv)


def run_parsed(parser: argparse.ArgumentParser, argv: list[str] | None = None) -> int:
    """Parse ``argv`` and run the chosen subcommand; input errors print one line, exit 2."""
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # for the records of a run
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except TdeError as e:
        print(f"tde {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

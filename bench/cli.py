"""``tde bench ...``: speed benchmarks (ratios measured side by side in one run)."""

from __future__ import annotations

import argparse
import importlib

# name -> module with ``add_arguments(parser)`` and ``run(args) -> int``
BENCHMARKS: dict[str, str] = {
    "accuracy": "bench.accuracy",
    "cluster": "bench.cluster",
    "decoder": "bench.decoder",
    "episode": "bench.episode",
    "round": "bench.round",
    "scale": "bench.scale",
}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="run a speed benchmark")
    bsub = p.add_subparsers(dest="bench", metavar="BENCH", required=True)
    for name, module in BENCHMARKS.items():
        bp = bsub.add_parser(name, help=f"benchmark: {name}")
        bp.set_defaults(func=lambda args, m=module: importlib.import_module(m).run(args))
        bp.set_defaults(_module=module)
        _add_args_lazily(bp, module)


def _add_args_lazily(parser: argparse.ArgumentParser, module: str) -> None:
    importlib.import_module(module).add_arguments(parser)

"""``tde demo``: the project's main job (see README)."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the main job on the built-in default map")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from bench.decoder import run as bench_decoder

    ns = argparse.Namespace(json=False, seed=0, repeats=3)
    return bench_decoder(ns)

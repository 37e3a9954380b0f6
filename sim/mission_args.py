"""The map, start/goal and parameter flags of every command that runs a mission, resolved.

:func:`add_map_arguments` adds them to a parser; :func:`resolve_mission` turns the parsed
flags into the map and the parameters, checked before any work. Used by ``tde sim``,
``tde experiment`` (:mod:`sim.cli`) and its link budget (:mod:`sim.link_budget_cli`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from common.cli.argtypes import cell, make_out_dir, map_size, unit_float
from common.errors import UserError
from common.grid import GridMap
from common.params import Params, load_params


def add_map_arguments(p: argparse.ArgumentParser) -> None:
    """Map, start/goal and parameter flags shared by every command that runs a mission."""
    p.add_argument("--config", type=Path, help="TOML file with a [params] table")
    p.add_argument("--map", type=Path, help="map file (.yaml ROS map_server, .map Moving AI, .npy);"
                   " default: the built-in 64 x 64 Jacksboro terrain map")
    p.add_argument("--map-size", type=map_size, metavar="H[xW]",
                   help="resample the map to this size by block means")
    p.add_argument("--map-unknown", type=unit_float, default=0.5, metavar="V",
                   help="value of a ROS map's unknown cells, in [0, 1] (default 0.5: "
                   "traversable; 1: a wall)")
    p.add_argument("--start", type=cell, metavar="R,C", help="Actor start (row,col)")
    p.add_argument("--goal", type=cell, metavar="R,C", help="Actor goal (row,col)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one parameter, e.g. --set beta=0.5 (repeatable)")


def resolve_mission(args: argparse.Namespace) -> tuple[GridMap, Params]:
    """Load the map and parameters, apply overrides, check start and goal before any work."""
    from common.maps import check_start_goal, default_map, load_map

    params = load_params(args.config) if args.config else Params()
    overrides: dict = {}
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep:
            raise UserError(f"--set expects KEY=VALUE, got {item!r}")
        overrides[key.strip()] = _toml_value(value.strip())
    if args.start:
        overrides["start"] = list(args.start)
    if args.goal:
        overrides["goal"] = list(args.goal)
    if overrides:
        merged = {**{k: getattr(params, k) for k in params.__dataclass_fields__}, **overrides}
        merged = {k: list(v) if isinstance(v, tuple) else v for k, v in merged.items()}
        params = Params.from_mapping(merged, source="command line")
    # the built-in map at another size is derived from its DEM at that size
    grid = (load_map(args.map, size=args.map_size, unknown=args.map_unknown) if args.map
            else default_map(args.map_size or 64))
    if getattr(args, "pairs", "fixed") == "fixed":  # random pairs are free and connected
        check_start_goal(grid, params.start, params.goal, eps=params.eps,
                         connectivity=params.connectivity)
    from common.codebook import default_codebook
    from common.codec import check_codebook_fits

    check_codebook_fits(params, default_codebook())  # not in every Sensor's every round
    if getattr(args, "out", None) is not None:
        make_out_dir(args.out)
    return grid, params


def _toml_value(text: str):
    from common.tomlfile import toml_value

    return toml_value(text)

"""``tde actor``, ``tde sensor`` and ``tde launch``: the distributed runtime's commands.

Each node is its own OS process with its own Zenoh session in peer mode; all read the same
mission TOML (:mod:`common.mission`) with the same overrides. Exit status: 0 the mission
ended (goal or step cap; a Sensor: done plan or signal), 2 bad input (message on stderr),
3 interrupted (Actor) or the Actor was lost (Sensor). Flags, endpoints and the
``--ready-lines`` protocol: ``docs/runtime.md``, "Commands". Also runnable without the
``tde`` entry point: ``python -m common.runtime_cli actor ...``.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from common.argtypes import make_out_dir
from common.errors import TdeError
from common.lifecycle import RateLimit, install_stop, setup_logging
from common.runtime_args import (
    add_mission_arguments,
    add_zenoh_arguments,
    load_cli_mission,
    open_bus,
)

__all__ = ["RateLimit", "install_stop", "main", "register", "setup_logging"]

log = logging.getLogger("tde.runtime")


def _vehicle_key(args: argparse.Namespace) -> bytes | None:
    """The ``--vehicle-signing-key-file`` key (a TdeError naming the file if unusable)."""
    if args.vehicle_signing_key_file is None:
        return None
    from common.mavlink.endpoints import read_signing_key_file, signing_key_from_text

    path = args.vehicle_signing_key_file
    text = read_signing_key_file(path)  # the error names the file
    try:
        return signing_key_from_text(text)
    except TdeError as e:
        raise TdeError(f"--vehicle-signing-key-file {path}: {e}") from None


def _line(args: argparse.Namespace, text: str) -> None:
    if args.ready_lines:
        print(text, flush=True)


# ------------------------------------------------------------------ tde actor
def run_actor_cmd(args: argparse.Namespace) -> int:
    from actor.runtime import run_actor

    setup_logging(args, "actor")
    mission = load_cli_mission(args)
    if args.out:
        make_out_dir(args.out)
    plog = recovered = contents = None
    if args.log is not None:
        from actor.replay import fault_wrapped, open_payload_log

        plog, recovered, contents = open_payload_log(args.log, mission)
        plog = fault_wrapped(plog, os.environ.get("TDE_FAULT_ACTOR_CRASH"))
    stop = install_stop(args)
    try:
        bus, framing, endpoints, _ = open_bus(args, mission, "actor", "actor")
    except BaseException:
        if plog is not None:
            plog.close()
        raise
    try:
        _line(args, "READY actor " + " ".join(endpoints))
        log.info("actor: listening on %s; waiting for Sensors %s", endpoints, mission.sensor_ids)

        def progress(info: dict[str, Any]) -> None:
            r, c = info["actor"]
            _line(args, f"ROUND {info['t']} {info['active']} {info['accepted']} {r} {c}")
            if info["active"] or info["t"] % 50 == 0:
                log.info(
                    "actor: round %d, %d/%d payloads, actor at (%d, %d)",
                    info["t"],
                    info["accepted"],
                    info["active"],
                    r,
                    c,
                )

        run = run_actor(
            mission,
            bus,
            stop=stop,
            progress=progress,
            framing=framing,
            record=bool(args.out),
            baseline=not args.no_baseline,
            payload_log=plog,
            recovered=recovered,
        )
    finally:
        bus.close()
        if plog is not None:
            plog.close()
    if contents is not None:
        from actor.replay import recovery_summary

        rec = run.summary["runtime"]
        rec["recovery"] = {**(rec["recovery"] or {}), **recovery_summary(contents)}
    if args.out:
        write_actor_outputs(args.out, mission, run, args.snapshot, figures=args.figures)
    _line(args, "DONE")
    s = run.summary
    if args.json:
        print(json.dumps(s), flush=True)
    elif not args.ready_lines:
        print(summary_line(s))
    return 3 if s["runtime"]["interrupted"] else 0


def summary_line(s: dict[str, Any]) -> str:
    """The one-line summary ``tde sim`` prints, plus the runtime's verdicts."""
    base = s.get("uninformed_cost")
    rt, v = s["runtime"], s["verdicts"]
    return (
        f"{s['method']}: reached_goal={s['reached_goal']} cost={s['cost']:.3f} "
        f"(uninformed {base:.3f}) "
        if base is not None
        else f"{s['method']}: reached_goal={s['reached_goal']} cost={s['cost']:.3f} "
    ) + (
        f"steps={s['steps']} bits={s['bits_total']} | rounds={rt['rounds_communicated']} "
        f"accepted={v['accepted']} stale={v['stale']} malformed={v['malformed']}"
    )


def write_actor_outputs(
    out: Path, mission: Any, run: Any, snapshots: list[int], *, figures: bool
) -> None:
    """summary.json, timing.json and (with ``figures``) the snapshot and decoded-map PNGs."""
    from dataclasses import asdict

    from sim.cli import write_episode_outputs

    out.mkdir(parents=True, exist_ok=True)
    (out / "timing.json").write_text(json.dumps([asdict(r) for r in run.timing]) + "\n")
    if figures:
        write_episode_outputs(out, mission.grid, run.result, run.summary, snapshots)
    else:
        (out / "summary.json").write_text(json.dumps(run.summary, indent=2) + "\n")


# ------------------------------------------------------------------ tde sensor
def tls_diagnosis(config: Any) -> Iterator[str]:
    """One line per ``tls/`` connect endpoint of ``config`` whose TLS handshake fails,
    each as soon as that endpoint's probe ends."""
    from common.transport.zenoh.tls_probe import diagnose_connect

    for probe in diagnose_connect(config):
        if not probe.ok:
            yield f"{probe.endpoint}: {probe.reason}"


def run_sensor_cmd(args: argparse.Namespace) -> int:
    from common.world import World
    from sensor.runtime import SimulatedBody, fly_vehicle, land_vehicle, run_sensor, sensor_logic

    setup_logging(args, f"sensor{args.id}")
    mission = load_cli_mission(args)
    if args.stats:
        make_out_dir(args.stats.parent, "--stats")
    if args.vehicle is not None:
        from common.mavlink.endpoints import VehicleError, check_endpoint

        try:
            check_endpoint(args.vehicle)
        except VehicleError as e:
            raise TdeError(f"--vehicle: {e}") from None
        mission.check_vehicles()
    if args.vehicle_signing_key_file is not None and args.vehicle is None:
        raise TdeError("--vehicle-signing-key-file is the key of a --vehicle: give --vehicle too")
    vehicle_key = _vehicle_key(args)
    if args.id not in mission.sensor_ids:
        raise TdeError(f"--id {args.id}: this mission has Sensors {mission.sensor_ids}")
    p = mission.run_params()
    logic, start = sensor_logic(mission, args.id)
    if args.start is not None:
        from common.grid import window_fits

        if not window_fits(args.start, (p.sensor_view, p.sensor_view), mission.grid.shape):
            raise TdeError(f"--start {args.start}: a {p.sensor_view}x{p.sensor_view} Sensor "
                           f"view there does not fit on the {mission.grid.height}x"
                           f"{mission.grid.width} map")
        start = args.start
    world = World(mission.grid, actor_view=p.actor_view, sensor_view=p.sensor_view,
                  sensor_speed=p.sensor_speed)
    stop = install_stop(args)
    vehicle = None
    if args.vehicle is not None:
        vehicle, body = fly_vehicle(args.vehicle, mission, args.id, world, start,
                                    signing_key=vehicle_key)
    else:
        body = SimulatedBody(world, start)
    try:
        bus, _, _, config = open_bus(args, mission, "sensor", f"sensor{args.id}")
        try:
            report = run_sensor(
                mission,
                args.id,
                bus,
                body,
                logic=logic,
                stop=stop,
                on_ready=lambda: _line(args, f"READY sensor {args.id}"),
                diagnose=lambda: tls_diagnosis(config),
            )
        finally:
            bus.close()
    finally:
        if vehicle is not None:
            land_vehicle(vehicle)
    if args.stats:
        args.stats.parent.mkdir(parents=True, exist_ok=True)
        args.stats.write_text(json.dumps(report.to_json()) + "\n")
    log.info("sensor %d: %s after %d rounds", args.id, report.outcome, len(report.rounds))
    _line(args, "DONE")
    return 3 if report.outcome == "actor_lost" else 0


# ------------------------------------------------------------------ registration
def _cells_arg(text: str):
    from sim.cli import _cell

    return _cell(text)


def _ints_arg(text: str) -> list[int]:
    from sim.cli import _ints

    return _ints(text)


def register(sub: argparse._SubParsersAction) -> None:
    a = sub.add_parser("actor", help="run the Actor as a Zenoh peer")
    add_mission_arguments(a)
    add_zenoh_arguments(a)
    a.add_argument("--out", type=Path, help="folder for summary.json, timing.json (and figures)")
    a.add_argument("--figures", action="store_true", help="also draw the figures into --out")
    a.add_argument(
        "--snapshot",
        type=_ints_arg,
        default=[],
        metavar="T1,T2",
        help="rounds of the Fig. 7-style snapshots (with --figures)",
    )
    a.add_argument(
        "--no-baseline",
        action="store_true",
        help="skip the in-process Uninformed run (uninformed_cost is null)",
    )
    a.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    a.add_argument(
        "--log",
        type=Path,
        metavar="FILE",
        help="append-only payload log; if FILE exists, replay it and resume (crash recovery)",
    )
    a.set_defaults(func=run_actor_cmd)

    s = sub.add_parser("sensor", help="run one Sensor as a Zenoh peer")
    s.add_argument("--id", type=int, required=True, help="Sensor id (1..N)")
    add_mission_arguments(s)
    add_zenoh_arguments(s)
    s.add_argument(
        "--start", type=_cells_arg, metavar="R,C", help="start cell (default: the mission's)"
    )
    s.add_argument(
        "--vehicle",
        metavar="ENDPOINT",
        help="fly a MAVLink vehicle at this pymavlink endpoint (udpout:HOST:PORT)",
    )
    s.add_argument(
        "--vehicle-signing-key-file",
        type=Path,
        metavar="PATH",
        help="MAVLink 2 signing key of that vehicle (64 hex digits or a passphrase, as "
        "tde vehicle --signing-key-file)",
    )
    s.add_argument("--stats", type=Path, help="write the Sensor's report (JSON) here on exit")
    s.set_defaults(func=run_sensor_cmd)

    from sim.launch import add_arguments as launch_arguments
    from sim.launch import run as launch_run

    la = sub.add_parser("launch", help="run Actor + Sensors as local processes over Zenoh")
    launch_arguments(la)
    la.set_defaults(func=launch_run)


def main(argv: list[str] | None = None) -> int:
    """``python -m common.runtime_cli``: only the runtime commands (light for child processes)."""
    from common.cli import run_parsed

    parser = argparse.ArgumentParser(prog="tde")
    register(parser.add_subparsers(dest="command", metavar="COMMAND", required=True))
    return run_parsed(parser, argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

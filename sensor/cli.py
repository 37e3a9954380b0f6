"""``tde sensor``: one Sensor of a distributed mission as a Zenoh peer.

Its own OS process with its own Zenoh session in peer mode, reading the same mission TOML
(:mod:`common.mission`) with the same overrides as the Actor; the loop is
:func:`sensor.runtime.run_sensor`, on a simulated body or (``--vehicle``) a MAVLink
vehicle. Exit status: 0 the mission ended (done plan or signal), 2 bad input (message on
stderr), 3 the Actor was lost. Flags, endpoints and the ``--ready-lines`` protocol:
``docs/runtime.md``, "Commands". Also runnable without the ``tde`` entry point:
``python -m sim.runtime_cli sensor ...``.
"""

from __future__ import annotations

import argparse
import json
import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from common.cli.argtypes import cell, make_out_dir
from common.cli.lifecycle import install_stop, setup_logging
from common.cli.runtime_args import (
    add_mission_arguments,
    add_zenoh_arguments,
    dialled,
    links_text,
    load_cli_mission,
    open_bus,
    ready_line,
)
from common.errors import TdeError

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


def tls_diagnosis(config: Any) -> Iterator[str]:
    """One line per ``tls/`` connect endpoint of ``config`` whose TLS handshake fails,
    each as soon as that endpoint's probe ends."""
    from common.transport.zenoh.tls_probe import diagnose_connect

    for probe in diagnose_connect(config):
        if not probe.ok:
            yield f"{probe.endpoint}: {probe.reason}"


def run_sensor_cmd(args: argparse.Namespace) -> int:
    from common.world import World
    from sensor.runtime import SimulatedBody, sensor_logic
    from sensor.vehicle_body import fly_vehicle, land_vehicle

    setup_logging(args, f"sensor{args.id}")
    mission = load_cli_mission(args)
    if args.stats:
        make_out_dir(args.stats.parent, "--stats")
    vehicle_key = _check_vehicle_flags(args, mission)
    if args.id not in mission.sensor_ids:
        raise TdeError(f"--id {args.id}: this mission has Sensors {mission.sensor_ids}")
    p = mission.run_params()
    logic, start = sensor_logic(mission, args.id)
    start = _start_cell(args, mission, p, start)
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
        report = _run_on_bus(args, mission, body, logic, stop)
    finally:
        if vehicle is not None:
            land_vehicle(vehicle)
    return _finish(args, report)


def _check_vehicle_flags(args: argparse.Namespace, mission: Any) -> bytes | None:
    """Check ``--vehicle`` and the mission's vehicle settings; the vehicle's signing key."""
    if args.vehicle is not None:
        from common.mavlink.endpoints import VehicleError, check_endpoint

        try:
            check_endpoint(args.vehicle)
        except VehicleError as e:
            raise TdeError(f"--vehicle: {e}") from None
        mission.check_vehicles()
    if args.vehicle_signing_key_file is not None and args.vehicle is None:
        raise TdeError("--vehicle-signing-key-file is the key of a --vehicle: give --vehicle too")
    return _vehicle_key(args)


def _start_cell(args: argparse.Namespace, mission: Any, p: Any, default: Any) -> Any:
    """``--start`` if given (its Sensor view must fit on the map), else ``default``."""
    if args.start is None:
        return default
    from common.grid import window_fits

    if not window_fits(args.start, (p.sensor_view, p.sensor_view), mission.grid.shape):
        raise TdeError(f"--start {args.start}: a {p.sensor_view}x{p.sensor_view} Sensor "
                       f"view there does not fit on the {mission.grid.height}x"
                       f"{mission.grid.width} map")
    return args.start


def _run_on_bus(args: argparse.Namespace, mission: Any, body: Any, logic: Any,
                stop: Any) -> Any:
    """Open this Sensor's bus, run the mission on it with ``body``, close the bus."""
    from sensor.runtime import run_sensor

    bus, _, listening, config = open_bus(args, mission, "sensor", f"sensor{args.id}")
    log.info("sensor %d: %s; waiting up to %.1f s for the Actor (presence token l/a)",
             args.id, links_text(config, listening), mission.join_timeout_s)
    try:
        return run_sensor(
            mission,
            args.id,
            bus,
            body,
            logic=logic,
            stop=stop,
            on_ready=lambda: ready_line(args, f"READY sensor {args.id}"),
            diagnose=lambda: tls_diagnosis(config),
            dialled=dialled(config),
            progress_every=args.progress_every,
        )
    finally:
        bus.close()


def _finish(args: argparse.Namespace, report: Any) -> int:
    """Write ``--stats``, log the outcome, say DONE; the exit status (3: the Actor was lost)."""
    if args.stats:
        args.stats.parent.mkdir(parents=True, exist_ok=True)
        args.stats.write_text(json.dumps(report.to_json()) + "\n")
    log.info("sensor %d: %s after %d rounds", args.id, report.outcome, len(report.rounds))
    ready_line(args, "DONE")
    return 3 if report.outcome == "actor_lost" else 0


def register(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser("sensor", help="run one Sensor as a Zenoh peer")
    s.add_argument("--id", type=int, required=True, help="Sensor id (1..N)")
    add_mission_arguments(s)
    add_zenoh_arguments(s)
    s.add_argument(
        "--start", type=cell, metavar="R,C", help="start cell (default: the mission's)"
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

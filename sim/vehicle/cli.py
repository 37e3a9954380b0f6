"""``tde vehicle``: run one simulated copter behind MAVLink 2 endpoints.

Settings come from built-in defaults, then the ``[vehicle]`` table of ``--config
FILE`` (TOML, keys named as the flags with ``_`` for ``-``), then the flags. On start
the vehicle prints one line to stdout, ``READY sysid=N ENDPOINT...`` with the endpoints
as bound (``udpin:127.0.0.1:0`` picks a free port and reports it), and logs to stderr.
SIGTERM or SIGINT stops it cleanly (exit status 0).

For testing without the ``tde`` entry point: ``python -m sim.vehicle.cli --id 1 ...``.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from pathlib import Path
from typing import Any

from common.errors import TdeError, UserError
from common.tomlfile import read_toml

# name -> (kind, default, help); kind: float, int, bool, pair (two ints), str
SETTINGS: dict[str, tuple[str, Any, str]] = {
    "speedup": ("float", 1.0, "simulated seconds per wall second"),
    "lockstep": ("bool", False, "advance time only on TDE_STEP commands (31010)"),
    "telemetry_hz": ("float", 5.0, "SYS_STATUS / GLOBAL_POSITION_INT / LOCAL_POSITION_NED rate"),
    "heartbeat_hz": ("float", 1.0, "HEARTBEAT / EXTENDED_SYS_STATE rate"),
    "physics_dt": ("float", 0.02, "physics step, simulated seconds"),
    "failsafe": ("float", 3.0, "wall seconds of silence before holding position (0: off)"),
    "max_speed": ("float", 5.0, "horizontal speed limit, m/s"),
    "max_climb": ("float", 2.5, "climb speed limit, m/s"),
    "max_descent": ("float", 1.5, "descent speed limit, m/s"),
    "max_accel": ("float", 2.5, "acceleration limit, m/s^2"),
    "max_alt": ("float", 120.0, "altitude fence above home, m"),
    "map_shape": ("pair", (64, 64), "map ROWS,COLS: the geofence"),
    "home_cell": ("pair", (0, 0), "home cell ROW,COL"),
    "cell_size": ("float", 5.0, "cell side, m"),
    "home_lat": ("float", 33.7756, "home latitude, degrees"),
    "home_lon": ("float", -84.3963, "home longitude, degrees"),
    "home_alt": ("float", 290.0, "home ground altitude above mean sea level, m"),
    "signing_key": ("str", None, "MAVLink 2 signing key: 64 hex digits or a passphrase"),
}


#: The flag that sets each field of VehicleConfig, GeoFrame and KinematicLimits (and the
#: speed-up): errors from building the configuration name the flag, not the field.
FLAG_OF_FIELD = {
    "sysid": "--id", "speedup": "--speedup", "physics_dt_s": "--physics-dt",
    "telemetry_hz": "--telemetry-hz", "heartbeat_hz": "--heartbeat-hz",
    "failsafe_timeout_s": "--failsafe", "max_alt_m": "--max-alt",
    "max_speed_mps": "--max-speed", "max_climb_mps": "--max-climb",
    "max_descent_mps": "--max-descent", "max_accel_mps2": "--max-accel",
    "map_shape": "--map-shape", "home_cell": "--home-cell", "cell_size_m": "--cell-size",
    "home_lat_deg": "--home-lat", "home_lon_deg": "--home-lon", "home_alt_amsl_m": "--home-alt",
}


def _flag_error(e: TdeError) -> UserError:
    """``e`` ("FIELD must be ...") as a UserError naming the flag ("--FLAG: must be ...")."""
    text = str(e)
    for name, flag in FLAG_OF_FIELD.items():
        if text.startswith(name + " "):
            return UserError(f"{flag}: {text[len(name) + 1:]}")
    return UserError(text)


def _pair(text: str) -> tuple[int, int]:
    parts = text.replace(" ", "").split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected two integers A,B, got {text!r}")
    try:
        return int(parts[0]), int(parts[1])
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected two integers A,B, got {text!r}") from None


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--id", type=int, required=True, help="MAVLink system id (1-255)")
    p.add_argument("--mavlink", action="append", required=True, metavar="ENDPOINT",
                   help="udpin:HOST:PORT, tcpin:HOST:PORT, udpout:... or tcp:... (repeatable)")
    p.add_argument("--config", type=Path, help="TOML file with a [vehicle] table")
    p.add_argument("--signing-key-file", type=Path, help="file holding the signing key")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    p.add_argument("--exit-with-parent", action="store_true",
                   help="stop when the parent process is gone (tde launch sets it)")
    for name, (kind, default, text) in SETTINGS.items():
        flag = "--" + name.replace("_", "-")
        if kind == "bool":
            p.add_argument(flag, action="store_true", default=None, help=text)
        else:
            conv = {"float": float, "int": int, "pair": _pair, "str": str}[kind]
            p.add_argument(flag, type=conv, default=None, help=f"{text} (default {default})")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("vehicle", help="run a simulated MAVLink 2 copter")
    add_arguments(p)
    p.set_defaults(func=run)


def _check_value(source: str, name: str, value: Any) -> Any:
    kind = SETTINGS[name][0]
    ok = {
        "float": isinstance(value, int | float) and not isinstance(value, bool),
        "int": isinstance(value, int) and not isinstance(value, bool),
        "bool": isinstance(value, bool),
        "pair": isinstance(value, list | tuple) and len(value) == 2
        and all(isinstance(x, int) and not isinstance(x, bool) for x in value),
        "str": isinstance(value, str),
    }[kind]
    if not ok:
        raise UserError(f"{source}: {name} must be a {kind}, got {value!r}")
    return tuple(value) if kind == "pair" else value


def load_settings(args: argparse.Namespace) -> dict[str, Any]:
    """Defaults, then the ``[vehicle]`` table of ``args.config``, then the flags."""
    settings = {name: default for name, (_, default, _) in SETTINGS.items()}
    if args.config is not None:
        data = read_toml(args.config, UserError)
        table = data.get("vehicle", {})
        if not isinstance(table, dict):
            raise UserError(f"{args.config}: [vehicle] must be a table")
        for key, value in table.items():
            if key not in SETTINGS:
                raise UserError(f"{args.config}: unknown vehicle setting {key!r} "
                                f"(known: {', '.join(SETTINGS)})")
            settings[key] = _check_value(str(args.config), key, value)
    for name in SETTINGS:
        value = getattr(args, name, None)
        if value is not None:
            settings[name] = value
    if args.signing_key_file is not None:
        from common.mavlink.endpoints import read_signing_key_file

        settings["signing_key"] = read_signing_key_file(args.signing_key_file)
    return settings


def build_config(sysid: int, s: dict[str, Any]) -> Any:
    """A :class:`VehicleConfig` from merged settings; a UserError naming the flag (the
    ``[vehicle]`` key is the flag's name with ``_``) when a value is out of range. The
    speed-up, which is the clock's, is checked here too."""
    from common.mavlink.endpoints import signing_key_from_text
    from common.mavlink.geo import GeoFrame
    from sim.vehicle.config import check_speedup
    from sim.vehicle.kinematics import KinematicLimits
    from sim.vehicle.mavlink_vehicle import VehicleConfig

    failsafe = s["failsafe"]
    if not (math.isfinite(failsafe) and failsafe >= 0):  # also NaN
        raise UserError(f"--failsafe: must be a number of wall seconds >= 0 (0: off), "
                        f"got {failsafe!r}")
    try:
        check_speedup(s["speedup"])
        geo = GeoFrame(map_shape=s["map_shape"], home_cell=s["home_cell"],
                       cell_size_m=s["cell_size"], home_lat_deg=s["home_lat"],
                       home_lon_deg=s["home_lon"], home_alt_amsl_m=s["home_alt"])
        limits = KinematicLimits(max_speed_mps=s["max_speed"], max_climb_mps=s["max_climb"],
                                 max_descent_mps=s["max_descent"], max_accel_mps2=s["max_accel"])
        key = s["signing_key"]
        return VehicleConfig(
            sysid=sysid, geo=geo, limits=limits, physics_dt_s=s["physics_dt"],
            telemetry_hz=s["telemetry_hz"], heartbeat_hz=s["heartbeat_hz"],
            failsafe_timeout_s=failsafe if failsafe > 0 else None,
            lockstep=s["lockstep"], max_alt_m=s["max_alt"],
            signing_key=signing_key_from_text(key) if key is not None else None,
        )
    except TdeError as e:
        raise _flag_error(e) from None


def run(args: argparse.Namespace) -> int:
    from common.cli.lifecycle import install_stop
    from sim.vehicle.mavlink_vehicle import Vehicle, WallClock

    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        stream=sys.stderr, format="vehicle %(levelname)s %(message)s")
    # pymavlink logs one INFO line per badly signed packet ("sig mismatch"): a flood of them
    # must not flood the log (they are counted in VehicleStats.bad_signature); -v shows them
    logging.getLogger("pymavlink").setLevel(logging.DEBUG if args.verbose else logging.WARNING)
    settings = load_settings(args)
    config = build_config(args.id, settings)
    vehicle = Vehicle(config, list(args.mavlink), WallClock(settings["speedup"]))
    stop = install_stop(args, logging.getLogger("tde.vehicle"))
    try:
        print("READY", f"sysid={config.sysid}", *vehicle.endpoints, flush=True)
        mode = "lockstep" if config.lockstep else f"speed-up {settings['speedup']:g}"
        logging.getLogger("tde.vehicle").info(
            "sysid %d serving %s (%s)", config.sysid, " ".join(vehicle.endpoints), mode)
        vehicle.serve(stop)
    finally:
        vehicle.close()
        logging.getLogger("tde.vehicle").info("stopped: %s", vehicle.stats)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="tde-vehicle", description=__doc__.splitlines()[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except TdeError as e:
        print(f"tde vehicle: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

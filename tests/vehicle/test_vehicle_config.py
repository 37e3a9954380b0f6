"""Physical bounds of the vehicle's settings: every value the configuration accepts can be
flown and reported in MAVLink's fixed-width fields; values beyond the bounds are refused
where they are defined, naming the field."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest

from common.mavlink.endpoints import VehicleError, check_endpoint
from common.mavlink.geo import MAX_MAP_EXTENT_M, GeoError, GeoFrame
from sensor.vehicle_link import VehicleLink, VehicleLinkError
from sim.vehicle import kinematics as kin
from sim.vehicle.cli import main
from sim.vehicle.config import MAX_ALT_M, MAX_SPEEDUP, VehicleConfig
from sim.vehicle.mavlink_vehicle import ManualClock, Vehicle, WallClock
from sim.vehicle.telemetry import STREAM_ORDER
from tests.vehicle.mavlink_helpers import config, ml

# -- refused beyond the bounds ----------------------------------------------------------------


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"home_alt_amsl_m": 3e6}, "home_alt_amsl_m"), ({"home_alt_amsl_m": -1001.0}, "home_alt"),
    ({"home_alt_amsl_m": math.inf}, "home_alt"), ({"cell_size_m": 200_000.0}, "cell_size_m"),
    ({"map_shape": (20_001, 1), "cell_size_m": 5.0}, "100000 m"),
])
def test_geo_frame_bounds(kwargs, field) -> None:
    with pytest.raises(GeoError, match=field):
        GeoFrame(**kwargs)


def test_geo_frame_bounds_are_inclusive() -> None:
    GeoFrame(home_alt_amsl_m=10_000.0)
    GeoFrame(home_alt_amsl_m=-1000.0)
    GeoFrame(map_shape=(20_000, 1), cell_size_m=5.0)  # exactly 100 km


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"max_speed_mps": 301.0}, "max_speed_mps"), ({"max_climb_mps": 1e6}, "max_climb_mps"),
    ({"max_descent_mps": 400.0}, "max_descent_mps"), ({"max_accel_mps2": 1e6}, "max_accel"),
    ({"max_speed_mps": -1.0}, "max_speed_mps must be a positive number of m/s"),
])
def test_kinematic_limit_bounds(kwargs, field) -> None:
    with pytest.raises(kin.KinematicsError, match=field):
        kin.KinematicLimits(**kwargs)


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"max_alt_m": 1e7}, "max_alt_m"), ({"max_alt_m": 10_000.5}, "max_alt_m"),
    ({"physics_dt_s": 1e-320}, "physics_dt_s"), ({"physics_dt_s": 1e-5}, "physics_dt_s"),
    ({"physics_dt_s": 1.5}, "physics_dt_s"), ({"heartbeat_hz": 1e-320}, "heartbeat_hz"),
    ({"telemetry_hz": 1e-4}, "telemetry_hz"), ({"telemetry_hz": math.nan}, "telemetry_hz"),
])
def test_vehicle_config_bounds(kwargs, field) -> None:
    with pytest.raises(VehicleError, match=field):
        VehicleConfig(**kwargs)


def test_slowest_rates_and_shortest_step_are_accepted() -> None:
    cfg = VehicleConfig(physics_dt_s=1e-3, heartbeat_hz=1e-3, telemetry_hz=1e-3)
    assert cfg.interval_steps(cfg.heartbeat_hz) == 1_000_000


@pytest.mark.parametrize("factor", [1e20, MAX_SPEEDUP * 1.001, 0.0, -1.0, math.nan, math.inf])
def test_speedup_is_capped(factor) -> None:
    with pytest.raises(VehicleError, match="speedup"):
        WallClock(factor)
    assert WallClock(MAX_SPEEDUP).factor == MAX_SPEEDUP


# -- at the bounds every message still encodes --------------------------------------------------


@pytest.mark.mavlink
@pytest.mark.parametrize(("lat", "lon", "home"), [(-80.0, 180.0, "nw"), (80.0, -180.0, "se")])
def test_every_message_encodes_at_the_extremes(lat, lon, home) -> None:
    """The largest map at 80 degrees of latitude on the antimeridian, the highest home and
    fence, the fastest limits, the far corner at full speed: nothing overflows."""
    rows = int(MAX_MAP_EXTENT_M / 1000.0)
    home_cell, far = ((0, 0), (rows - 1, rows - 1)) if home == "nw" \
        else ((rows - 1, rows - 1), (0, 0))
    geo = GeoFrame(map_shape=(rows, rows), home_cell=home_cell, cell_size_m=1000.0,
                   home_lat_deg=lat, home_lon_deg=lon, home_alt_amsl_m=10_000.0)
    limits = kin.KinematicLimits(max_speed_mps=300.0, max_climb_mps=300.0,
                                 max_descent_mps=300.0, max_accel_mps2=100.0)
    v = Vehicle(config(geo=geo, limits=limits, max_alt_m=MAX_ALT_M), ["udpin:127.0.0.1:0"],
                ManualClock())
    try:
        position = (*geo.cell_to_ned(far), -MAX_ALT_M)
        body = kin.KinematicState(position=position, velocity=(300.0, -300.0, 300.0))
        v.state = kin.CopterState(body=body, mode=kin.CopterMode.GUIDED, armed=True,
                                  airborne=True, target=position)
        for msgid in (*STREAM_ORDER, ml.MAVLINK_MSG_ID_HOME_POSITION,
                      ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION):
            assert v.telemetry.send(msgid)
        assert abs(geo.ned_to_latlon(*position[:2])[1]) > 180.0  # past the antimeridian
    finally:
        v.close()


# -- `tde vehicle`: errors name the flag -------------------------------------------------------

BASE = ["--mavlink", "udpin:127.0.0.1:0"]


@pytest.mark.parametrize(("flags", "message"), [
    (["--id", "0"], "--id: must be an integer in [1, 255], got 0"),
    (["--speedup", "nan"], "--speedup: must be a positive number"),
    (["--speedup", "1e20"], "(at most 10000), got 1e+20"),
    (["--max-speed", "-1"], "--max-speed: must be a positive number of m/s (at most 300), got -1"),
    (["--max-climb", "1e6"], "--max-climb: must be"),
    (["--max-accel", "1e6"], "--max-accel: must be a positive number of m/s^2"),
    (["--max-alt", "1e7"], "--max-alt: must be a positive number of m (at most 10000)"),
    (["--failsafe", "inf"], "--failsafe: must be a number of wall seconds >= 0"),
    (["--heartbeat-hz", "1e-320"], "--heartbeat-hz: must be a number of Hz >= 0.001"),
    (["--telemetry-hz", "0"], "--telemetry-hz: must be"),
    (["--physics-dt", "1e-320"], "--physics-dt: must be a number of s in [0.001, 1]"),
    (["--physics-dt", "1e-5"], "--physics-dt:"),
    (["--home-alt", "3e6"], "--home-alt: must lie in [-1000, 10000] m"),
    (["--home-lat", "85"], "--home-lat: must lie in [-80, 80]"),
    (["--cell-size", "200000"], "--cell-size: 200000 m makes the 64x64 map"),
    (["--map-shape", "0,3"], "--map-shape: must be two positive integers"),
])
def test_cli_errors_name_the_flag(capsys, flags, message) -> None:
    argv = ["--id", "1", *BASE, *flags] if flags[0] != "--id" else [*flags, *BASE]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"tde vehicle: error: {flags[0]}: ") and message in err


def test_cli_config_file_errors_name_the_flag_too(tmp_path, capsys) -> None:
    cfg = tmp_path / "v.toml"
    cfg.write_text("[vehicle]\nmax_speed = -1.0\n")
    assert main(["--id", "1", *BASE, "--config", str(cfg)]) == 2
    assert "--max-speed: must be a positive number of m/s" in capsys.readouterr().err


@pytest.mark.parametrize("flags", [["--heartbeat-hz", "1e-320"], ["--physics-dt", "1e-320"],
                                   ["--speedup", "1e20"], ["--home-alt", "3e6"]])
def test_cli_process_exits_2_without_a_traceback(flags) -> None:
    out = subprocess.run([sys.executable, "-m", "sim.vehicle.cli", "--id", "1", *BASE, *flags],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2, out.stderr
    assert flags[0] + ":" in out.stderr and "Traceback" not in out.stderr


# -- endpoints: checked where they are given ----------------------------------------------------


@pytest.mark.parametrize("endpoint", ["udpout:127.0.0.1:0", "tcp:localhost:0"])
def test_port_0_is_only_for_listening_endpoints(endpoint, capsys) -> None:
    with pytest.raises(VehicleError, match="port 0"):
        check_endpoint(endpoint)
    assert main(["--id", "1", "--mavlink", endpoint]) == 2  # it used to start, sending nowhere
    assert "port 0 (any free port) is only for" in capsys.readouterr().err
    assert check_endpoint("udpin:127.0.0.1:0") == ("udpin", "127.0.0.1", 0)


BAD_VEHICLE_ENDPOINTS = ["udpout:127.0.0.1:99999", "/etc/passwd", "", "udpout:127.0.0.1:0"]


@pytest.mark.parametrize("endpoint", BAD_VEHICLE_ENDPOINTS)
def test_vehicle_link_checks_its_endpoint(endpoint) -> None:
    link = VehicleLink(endpoint, sysid=1, geo=GeoFrame(), heartbeat_period=None)
    with pytest.raises(VehicleLinkError, match="cannot open: endpoint"):
        link.connect()


@pytest.mark.parametrize("endpoint", BAD_VEHICLE_ENDPOINTS)
def test_tde_sensor_checks_its_vehicle_endpoint(endpoint) -> None:
    """An OverflowError or io.UnsupportedOperation traceback (exit 1) before; '' flew
    without a vehicle."""
    out = subprocess.run([sys.executable, "-m", "deploy.main", "sensor", "--id", "1",
                          "--vehicle", endpoint], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2, out.stderr
    assert "error: --vehicle: endpoint" in out.stderr and "Traceback" not in out.stderr

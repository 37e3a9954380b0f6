"""The MAVLink shim of the simulated vehicle, driven by a raw pymavlink client on loopback:
heartbeat and telemetry, requested messages, parameters, lockstep, transports, configuration."""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np
import pytest

from common.mavlink.geo import GeoFrame
from common.mavlink.protocol import CopterMode
from sim.vehicle.cli import build_config, load_settings, main
from sim.vehicle.kinematics import KinematicLimits
from sim.vehicle.mavlink_vehicle import (
    MAV_CMD_TDE_STEP,
    ManualClock,
    Vehicle,
    VehicleConfig,
    VehicleError,
    WallClock,
    check_endpoint,
)
from sim.vehicle.process import client_endpoint
from tests.vehicle.mavlink_helpers import NAN, SYSID, Client, R, config, ml

# -- what a ground station needs ------------------------------------------------------------


@pytest.mark.mavlink
def test_heartbeat_and_takeoff_sequence(launch) -> None:
    _v, c = launch()
    hb = c.recv("HEARTBEAT")
    assert (hb.type, hb.autopilot) == (ml.MAV_TYPE_QUADROTOR, ml.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert hb.custom_mode == CopterMode.STABILIZE and hb.system_status == ml.MAV_STATE_STANDBY
    assert hb.base_mode & ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED
    c.fly(10.0)
    hb = c.recv("HEARTBEAT", cond=lambda m: m.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb.custom_mode == CopterMode.GUIDED and hb.system_status == ml.MAV_STATE_ACTIVE
    gpi = c.wait_altitude(10.0)
    assert gpi is not None
    assert (gpi.lat, gpi.lon) == (337756000, -843963000)  # the home cell, degE7
    assert gpi.alt == 300_000  # 290 m ground + 10 m, in mm
    lpn = c.recv("LOCAL_POSITION_NED", cond=lambda m: m.time_boot_ms >= gpi.time_boot_ms)
    assert (lpn.x, lpn.y, lpn.z) == (0.0, 0.0, -10.0)
    assert c.recv("EXTENDED_SYS_STATE").landed_state == ml.MAV_LANDED_STATE_IN_AIR
    assert c.recv("SYS_STATUS") is not None


@pytest.mark.mavlink
def test_sys_status_reports_the_geofence_present_enabled_and_healthy(launch) -> None:
    """The vehicle enforces a geofence; without these bits MAVProxy says "fence breach"."""
    _, c = launch()
    st = c.recv("SYS_STATUS")
    fence = ml.MAV_SYS_STATUS_GEOFENCE
    for bits in (st.onboard_control_sensors_present, st.onboard_control_sensors_enabled,
                 st.onboard_control_sensors_health):
        assert bits & fence == fence and bits & ml.MAV_SYS_STATUS_SENSOR_GPS


@pytest.mark.mavlink
def test_repositioning_moves_the_vehicle_to_the_cell_centre(launch) -> None:
    _, c = launch()
    c.fly(10.0)
    assert c.wait_altitude(10.0) is not None
    geo = GeoFrame()
    lat, lon = geo.cell_to_latlon((2, 3))
    ack = c.command(ml.MAV_CMD_DO_REPOSITION, -1, 0, 0, math.nan, lat, lon, 10.0)
    assert ack.result == R.MAV_RESULT_ACCEPTED
    # COMMAND_LONG carries float32 degrees (~0.2 m here): the vehicle goes exactly where the
    # float32 latitude/longitude say, which is within half a metre of the cell centre
    n, e = geo.latlon_to_ned(float(np.float32(lat)), float(np.float32(lon)))
    assert math.hypot(n + 10.0, e - 15.0) < 0.5
    lpn = c.recv("LOCAL_POSITION_NED", 5.0, cond=lambda m: (m.vx, m.vy) == (0, 0)
                 and abs(m.x - n) < 1e-4 and abs(m.y - e) < 1e-4)
    assert lpn is not None and lpn.z == -10.0


def _latest(c: Client, mtype: str) -> Any:
    """The newest ``mtype`` message: drain what is queued, else wait for the next one."""
    last = None
    while (m := c.conn.recv_match(blocking=False)) is not None:
        if m.get_type() == mtype:
            last = m
    return last if last is not None else c.recv(mtype)


@pytest.mark.mavlink
def test_speedup_factor_scales_simulated_time(launch) -> None:
    _, c = launch(clock=WallClock(20.0))
    first = _latest(c, "LOCAL_POSITION_NED")
    t0 = time.monotonic()
    time.sleep(0.5)
    last = _latest(c, "LOCAL_POSITION_NED")
    wall = time.monotonic() - t0
    sim = (last.time_boot_ms - first.time_boot_ms) / 1000.0
    assert 20.0 * (wall - 0.1) <= sim <= 20.0 * (wall + 0.1)


# -- requested messages, intervals, parameters ---------------------------------------------------


@pytest.mark.mavlink
def test_home_position_and_autopilot_version(launch) -> None:
    _v, c = launch()
    assert c.result(ml.MAV_CMD_GET_HOME_POSITION) == R.MAV_RESULT_ACCEPTED
    home = c.recv("HOME_POSITION")
    assert (home.latitude, home.longitude, home.altitude) == (337756000, -843963000, 290_000)
    assert c.result(ml.MAV_CMD_REQUEST_MESSAGE, ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    ver = c.recv("AUTOPILOT_VERSION")
    assert ver.capabilities & ml.MAV_PROTOCOL_CAPABILITY_MAVLINK2 and ver.uid == SYSID


@pytest.mark.mavlink
def test_set_message_interval(launch) -> None:
    _v, c = launch()
    lpn = ml.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    assert c.result(ml.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, 100_000) == R.MAV_RESULT_ACCEPTED
    gpi = ml.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
    assert c.result(ml.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, -1) == R.MAV_RESULT_ACCEPTED
    c.recv("LOCAL_POSITION_NED")  # anything queued before the change is flushed below
    time.sleep(0.1)
    while c.conn.recv_match(blocking=False) is not None:
        pass
    times, gpis = [], 0
    deadline = time.monotonic() + 0.5
    while time.monotonic() < deadline:
        m = c.conn.recv_match(type=["LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"], blocking=True,
                              timeout=0.1)
        if m is not None and m.get_type() == "LOCAL_POSITION_NED":
            times.append(m.time_boot_ms)
        elif m is not None:
            gpis += 1
    assert len(times) > 20 and gpis == 0
    assert set(np.diff(times)) == {100}
    assert c.result(ml.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 0) == R.MAV_RESULT_ACCEPTED
    a = c.recv("GLOBAL_POSITION_INT")
    b = c.recv("GLOBAL_POSITION_INT")
    assert b.time_boot_ms - a.time_boot_ms == 200  # back to the default 5 Hz


@pytest.mark.mavlink
def test_parameters(launch) -> None:
    _v, c = launch(config(limits=KinematicLimits(max_speed_mps=4.0)))
    c.conn.mav.param_request_list_send(SYSID, 0)
    params = {}
    while (m := c.recv("PARAM_VALUE", 1.0)) is not None:
        params[m.param_id] = (m.param_value, m.param_index, m.param_count)
        if len(params) == m.param_count:
            break
    count = next(iter(params.values()))[2]
    assert len(params) == count and sorted(p[1] for p in params.values()) == list(range(count))
    assert params["SYSID_THISMAV"][0] == SYSID and params["WPNAV_SPEED"][0] == 400.0
    assert params["TDE_CELL_SIZE"][0] == 5.0 and params["TDE_SPEEDUP"][0] == 20.0
    c.conn.mav.param_request_read_send(SYSID, 0, b"TDE_MAP_ROWS", -1)
    assert c.recv("PARAM_VALUE").param_value == 64.0
    c.conn.mav.param_set_send(SYSID, 0, b"WPNAV_SPEED", 999.0, ml.MAV_PARAM_TYPE_REAL32)
    assert c.recv("PARAM_VALUE").param_value == 400.0  # read-only: the value is unchanged


# -- lockstep -------------------------------------------------------------------------------------


def _lockstep_run() -> list[tuple[str, dict[str, Any]]]:
    v = Vehicle(config(lockstep=True), ["udpin:127.0.0.1:0"], WallClock(1.0))
    stop = threading.Event()
    thread = threading.Thread(target=v.serve, args=(stop,), daemon=True)
    thread.start()
    c = Client(client_endpoint(v.endpoints[0]))
    seen: list[tuple[str, dict[str, Any]]] = []
    try:
        c.hello()
        n = 0

        def step(seconds: float) -> None:
            nonlocal n
            n += 1
            c.conn.mav.command_long_send(SYSID, 0, MAV_CMD_TDE_STEP, 0, seconds, n, 0, 0, 0, 0, 0)
            while (m := c.recv(["COMMAND_ACK", "HEARTBEAT", "SYS_STATUS", "LOCAL_POSITION_NED",
                                "GLOBAL_POSITION_INT", "EXTENDED_SYS_STATE", "STATUSTEXT"])):
                if m.get_type() == "COMMAND_ACK":
                    assert m.result == 0 and m.result_param2 == v.time_boot_ms
                    return
                seen.append((m.get_type(), m.to_dict()))
            raise AssertionError("no ack for TDE_STEP")

        step(0.0)
        time.sleep(0.2)  # wall time passes, simulated time does not
        step(0.0)
        assert seen == [] and v.steps == 0
        c.fly(10.0)
        step(7.3)
        lat, lon = GeoFrame().cell_to_latlon((3, 4))
        assert c.result(ml.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, lat, lon, 10) == 0
        for _ in range(20):
            step(0.25)
        assert c.result(ml.MAV_CMD_NAV_LAND) == 0
        step(12.0)
        # 7.3 s + 20 x 0.25 s + 12 s, each rounded to whole 20 ms steps (0.25 s -> 12 steps)
        assert v.time_boot_ms == 7300 + 20 * 240 + 12000 and not v.state.airborne
    finally:
        stop.set()
        thread.join(timeout=5)
        c.close()
        v.close()
    return seen


@pytest.mark.mavlink
def test_lockstep_runs_give_identical_telemetry() -> None:
    first, second = _lockstep_run(), _lockstep_run()
    assert len(first) > 100
    assert first == second
    lpn_times = [d["time_boot_ms"] for t, d in first if t == "LOCAL_POSITION_NED"]
    assert lpn_times == list(range(200, 24101, 200))  # every 10th 20 ms step, none missing


# -- transports, configuration --------------------------------------------------------------------


@pytest.mark.mavlink
def test_tcp_endpoint_serves_one_client_after_another(launch) -> None:
    v, c = launch(endpoint="tcpin:127.0.0.1:0")
    assert c.result(ml.MAV_CMD_DO_SET_MODE, 1, 4) == R.MAV_RESULT_ACCEPTED
    c.close()
    time.sleep(0.2)
    c2 = Client(client_endpoint(v.endpoints[0]))
    try:
        c2.hello()
        assert c2.recv("HEARTBEAT", 3.0) is not None
        assert c2.result(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1) == R.MAV_RESULT_ACCEPTED
    finally:
        c2.close()


@pytest.mark.mavlink
def test_a_silent_udp_client_is_dropped_after_10_s(launch) -> None:
    """docs/vehicle.md: a udpin client must send something at least every 10 s (pymavlink's
    udp_timeout); a silent one gets telemetry again as soon as it talks."""
    v, talker = launch(clock=WallClock(1.0))
    silent = Client(client_endpoint(v.endpoints[0]))
    try:
        silent.hello()
        assert silent.recv("HEARTBEAT", 2.0) is not None
        for _ in range(11):
            talker.hello()
            time.sleep(1.0)
        silent.drain()
        assert talker.recv("HEARTBEAT", 1.5) is not None
        assert silent.recv("HEARTBEAT", 1.5) is None
        silent.hello()
        assert silent.recv("HEARTBEAT", 1.5) is not None
    finally:
        silent.close()


@pytest.mark.mavlink
def test_a_udpin_port_that_is_taken_is_refused(capsys) -> None:
    """pymavlink binds udpin with SO_REUSEADDR: a second vehicle on the same fixed port
    used to start and silently take the first one's traffic."""
    from common.mavlink import mavutil

    first = Vehicle(config(), ["udpin:127.0.0.1:0"], ManualClock())
    try:
        taken = first.endpoints[0]
        with pytest.raises(VehicleError, match=f"endpoint '{taken}': cannot open: .*in use"):
            Vehicle(config(), [taken], ManualClock())
        assert main(["--id", "8", "--mavlink", taken]) == 2
        assert f"endpoint '{taken}': cannot open" in capsys.readouterr().err
        with pytest.raises(OSError, match="in use"):  # nor can a plain pymavlink udpin
            mavutil.mavlink_connection(taken)
    finally:
        first.close()
    Vehicle(config(), [taken], ManualClock()).close()  # free again once the first is gone


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"sysid": 0}, "sysid"), ({"sysid": 256}, "sysid"), ({"physics_dt_s": 0.0}, "physics_dt_s"),
    ({"telemetry_hz": -1.0}, "telemetry_hz"), ({"failsafe_timeout_s": NAN}, "failsafe_timeout_s"),
    ({"signing_key": b"short"}, "signing_key"), ({"max_alt_m": 0}, "max_alt_m"),
])
def test_bad_config_is_a_typed_error(kwargs, field) -> None:
    with pytest.raises(VehicleError, match=field):
        VehicleConfig(**kwargs)


@pytest.mark.parametrize("endpoint", ["udp:127.0.0.1", "serial:/dev/x:1", "udpin::5",
                                      "udpin:127.0.0.1:port", "tcpin:127.0.0.1:70000"])
def test_bad_endpoints_are_typed_errors(endpoint) -> None:
    with pytest.raises(VehicleError, match="endpoint"):
        check_endpoint(endpoint)
    with pytest.raises(VehicleError):
        Vehicle(config(), [endpoint], ManualClock())


def test_cli_settings_are_layered(tmp_path) -> None:
    import argparse

    from sim.vehicle.cli import add_arguments

    cfg = tmp_path / "v.toml"
    cfg.write_text('[vehicle]\nspeedup = 3.0\ncell_size = 2.0\nmap_shape = [10, 12]\n')
    p = argparse.ArgumentParser()
    add_arguments(p)
    args = p.parse_args(["--id", "4", "--mavlink", "udpin:127.0.0.1:0", "--config", str(cfg),
                         "--speedup", "7", "--lockstep", "--failsafe", "0"])
    s = load_settings(args)
    assert (s["speedup"], s["cell_size"], s["map_shape"], s["lockstep"]) == (7.0, 2.0, (10, 12),
                                                                          True)
    vc = build_config(4, s)
    assert vc.geo.cell_size_m == 2.0 and vc.failsafe_timeout_s is None and vc.lockstep


@pytest.mark.parametrize(("toml", "message"), [
    ("[vehicle]\nspeed = 3\n", "unknown vehicle setting 'speed'"),
    ("[vehicle]\nspeedup = 'fast'\n", "speedup must be a float"),
    ("[vehicle]\nmap_shape = [1]\n", "map_shape must be a pair"),
    ("[vehicle\n", "not valid TOML"),
])
def test_cli_config_errors_name_the_setting(tmp_path, capsys, toml, message) -> None:
    cfg = tmp_path / "v.toml"
    cfg.write_text(toml)
    assert main(["--id", "1", "--mavlink", "udpin:127.0.0.1:0", "--config", str(cfg)]) == 2
    assert message in capsys.readouterr().err


def test_cli_refuses_an_empty_signing_key_rather_than_fly_unsigned(tmp_path, capsys) -> None:
    empty = tmp_path / "empty.key"
    empty.write_text("")
    for flags in (["--signing-key", ""], ["--signing-key-file", str(empty)]):
        assert main(["--id", "1", "--mavlink", "udpin:127.0.0.1:0", *flags]) == 2
        assert "signing key: empty" in capsys.readouterr().err


def test_cli_rejects_a_negative_failsafe(capsys) -> None:
    assert main(["--id", "1", "--mavlink", "udpin:127.0.0.1:0", "--failsafe", "-1"]) == 2
    assert "--failsafe: must be a number of wall seconds >= 0" in capsys.readouterr().err


def test_cli_rejects_a_bad_home_cell(capsys) -> None:
    assert main(["--id", "1", "--mavlink", "udpin:127.0.0.1:0", "--home-cell", "70,0"]) == 2
    assert "--home-cell: (70, 0) is not a cell" in capsys.readouterr().err


"""The MAVLink shim of the simulated vehicle, driven by a raw pymavlink client on loopback."""

from __future__ import annotations

import contextlib
import hashlib
import math
import os
import socket
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

os.environ["MAVLINK20"] = "1"

import numpy as np
import pytest
from pymavlink import mavutil

from sim.vehicle.cli import build_config, load_settings, main
from sim.vehicle.geo import GeoFrame
from sim.vehicle.kinematics import CopterMode, KinematicLimits
from sim.vehicle.mavlink_vehicle import (
    MAV_CMD_TDE_STEP,
    ManualClock,
    Vehicle,
    VehicleConfig,
    VehicleError,
    WallClock,
    check_endpoint,
    signing_key_from_text,
)
from sim.vehicle.process import client_endpoint

ml: Any = mavutil.mavlink
SYSID = 7
R = ml  # MAV_RESULT_* names
KEY = hashlib.sha256(b"tde test key").digest()


class Client:
    """A minimal ground station: raw pymavlink, every wait bounded."""

    def __init__(self, endpoint: str, *, key: bytes | None = None, source_system: int = 255):
        self.conn = mavutil.mavlink_connection(endpoint, source_system=source_system,
                                               source_component=190)
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True)
        self.texts: list[str] = []

    def close(self) -> None:
        self.conn.close()

    def hello(self) -> None:
        self.conn.mav.heartbeat_send(ml.MAV_TYPE_GCS, ml.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def drain(self) -> None:
        self.texts.clear()
        while self.conn.recv_match(blocking=False) is not None:
            pass

    def recv(self, mtype: str | list[str], timeout: float = 2.0,
             cond: Callable[[Any], bool] | None = None) -> Any | None:
        """The next ``mtype`` message from the vehicle matching ``cond`` (STATUSTEXTs that
        go by are kept in ``texts``)."""
        types = {mtype} if isinstance(mtype, str) else set(mtype)
        deadline = time.monotonic() + timeout
        while (remaining := deadline - time.monotonic()) > 0:
            m = self.conn.recv_match(blocking=True, timeout=remaining)
            if m is None or m.get_srcSystem() != SYSID:
                continue
            if m.get_type() == "STATUSTEXT":
                self.texts.append(m.text)
            if m.get_type() in types and (cond is None or cond(m)):
                return m
        return None

    def command(self, command: int, *params: float, system: int = SYSID, comp: int = 0,
                conf: int = 0, timeout: float = 2.0) -> Any | None:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.drain()  # a full socket buffer would drop the ack
        self.conn.mav.command_long_send(system, comp, command, conf, *p)
        return self.recv("COMMAND_ACK", timeout, cond=lambda m: m.command == command)

    def result(self, command: int, *params: float, **kw: Any) -> int | None:
        ack = self.command(command, *params, **kw)
        return None if ack is None else ack.result

    def fly(self, alt: float = 10.0) -> None:
        assert self.result(ml.MAV_CMD_DO_SET_MODE, 1, CopterMode.GUIDED) == R.MAV_RESULT_ACCEPTED
        assert self.result(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1) == R.MAV_RESULT_ACCEPTED
        assert self.result(ml.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt) == R.MAV_RESULT_ACCEPTED

    def wait_altitude(self, alt: float, timeout: float = 5.0) -> Any | None:
        return self.recv("GLOBAL_POSITION_INT", timeout,
                         cond=lambda m: abs(m.relative_alt - alt * 1000) < 20)


def config(**kw: Any) -> VehicleConfig:
    kw.setdefault("failsafe_timeout_s", None)
    return VehicleConfig(sysid=SYSID, **kw)


@pytest.fixture
def launch() -> Iterator[Callable[..., tuple[Vehicle, Client]]]:
    """Start a vehicle serving in a thread (default: 20x real time) and a client for it."""
    stack = contextlib.ExitStack()

    def _launch(cfg: VehicleConfig | None = None, *, clock: Any = None,
                endpoint: str = "udpin:127.0.0.1:0", key: bytes | None = None,
                greet: bool = True) -> tuple[Vehicle, Client]:
        v = Vehicle(cfg or config(), [endpoint], clock or WallClock(20.0))
        stop = threading.Event()
        thread = threading.Thread(target=v.serve, args=(stop,), daemon=True)
        thread.start()

        def _stop() -> None:
            stop.set()
            thread.join(timeout=5)
            v.close()
            assert not thread.is_alive()

        stack.callback(_stop)
        c = Client(client_endpoint(v.endpoints[0]), key=key)
        stack.callback(c.close)
        if greet:
            c.hello()
            assert c.recv("HEARTBEAT", 3.0) is not None
        return v, c

    try:
        yield _launch
    finally:
        stack.close()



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


@pytest.mark.mavlink
@pytest.mark.parametrize(("comp", "answered"), [(0, True), (1, True), (42, False)])
def test_commands_to_component_zero_or_own_are_accepted(launch, comp, answered) -> None:
    v, c = launch()
    ack = c.command(ml.MAV_CMD_DO_SET_MODE, 1, CopterMode.GUIDED, comp=comp, timeout=0.5)
    assert (ack is not None) == answered
    if not answered:
        assert v.stats.not_for_me >= 1


@pytest.mark.mavlink
def test_commands_to_another_system_are_ignored(launch) -> None:
    v, c = launch()
    assert c.command(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1, system=SYSID + 1, timeout=0.5) is None
    assert not v.state.armed and v.stats.not_for_me == 1


# -- results: accepted, denied, failed, unsupported -------------------------------------------

NAN = math.nan
CASES: list[tuple[str, str, int, tuple[float, ...], int]] = [
    # (name, setup, command, params, expected result)
    ("unknown command", "ground", 4242, (), R.MAV_RESULT_UNSUPPORTED),
    ("takeoff not armed", "guided", ml.MAV_CMD_NAV_TAKEOFF, (0,) * 6 + (10,), R.MAV_RESULT_FAILED),
    ("takeoff in stabilize", "armed", ml.MAV_CMD_NAV_TAKEOFF, (0,) * 6 + (10,),
     R.MAV_RESULT_FAILED),
    ("takeoff NaN", "guided_armed", ml.MAV_CMD_NAV_TAKEOFF, (0,) * 6 + (NAN,), R.MAV_RESULT_DENIED),
    ("takeoff negative", "guided_armed", ml.MAV_CMD_NAV_TAKEOFF, (0,) * 6 + (-5,),
     R.MAV_RESULT_DENIED),
    ("takeoff above fence", "guided_armed", ml.MAV_CMD_NAV_TAKEOFF, (0,) * 6 + (500,),
     R.MAV_RESULT_DENIED),
    ("arm param 2", "ground", ml.MAV_CMD_COMPONENT_ARM_DISARM, (2,), R.MAV_RESULT_DENIED),
    ("arm in LAND", "land", ml.MAV_CMD_COMPONENT_ARM_DISARM, (1,), R.MAV_RESULT_FAILED),
    ("unknown mode", "ground", ml.MAV_CMD_DO_SET_MODE, (1, 99), R.MAV_RESULT_DENIED),
    ("mode NaN", "ground", ml.MAV_CMD_DO_SET_MODE, (1, NAN), R.MAV_RESULT_DENIED),
    ("mode no custom flag", "ground", ml.MAV_CMD_DO_SET_MODE, (0, 4), R.MAV_RESULT_DENIED),
    ("RTL on the ground", "ground", ml.MAV_CMD_NAV_RETURN_TO_LAUNCH, (), R.MAV_RESULT_FAILED),
    ("request unknown message", "ground", ml.MAV_CMD_REQUEST_MESSAGE, (9999,),
     R.MAV_RESULT_DENIED),
    ("interval of unstreamed msg", "ground", ml.MAV_CMD_SET_MESSAGE_INTERVAL, (242, 1e5),
     R.MAV_RESULT_DENIED),
    ("interval -5", "ground", ml.MAV_CMD_SET_MESSAGE_INTERVAL, (32, -5), R.MAV_RESULT_DENIED),
    ("step in real time", "ground", MAV_CMD_TDE_STEP, (1.0,), R.MAV_RESULT_DENIED),
    ("reposition on the ground", "guided_armed", ml.MAV_CMD_DO_REPOSITION,
     (-1, 0, 0, NAN, 33.7756, -84.3963, 10), R.MAV_RESULT_FAILED),
    ("reposition off the map", "flying", ml.MAV_CMD_DO_REPOSITION,
     (-1, 0, 0, NAN, 33.7766, -84.3963, 10), R.MAV_RESULT_DENIED),
    ("reposition NaN lat", "flying", ml.MAV_CMD_DO_REPOSITION,
     (-1, 0, 0, NAN, NAN, -84.3963, 10), R.MAV_RESULT_DENIED),
    ("reposition too high", "flying", ml.MAV_CMD_DO_REPOSITION,
     (-1, 0, 0, NAN, 33.7756, -84.3963, 1000), R.MAV_RESULT_DENIED),
    ("disarm in the air", "flying", ml.MAV_CMD_COMPONENT_ARM_DISARM, (0,), R.MAV_RESULT_FAILED),
    ("forced disarm in the air", "flying", ml.MAV_CMD_COMPONENT_ARM_DISARM, (0, 21196),
     R.MAV_RESULT_ACCEPTED),
    ("home position", "ground", ml.MAV_CMD_GET_HOME_POSITION, (), R.MAV_RESULT_ACCEPTED),
]


def _setup(c: Client, how: str) -> None:
    if how in ("guided", "guided_armed", "flying"):
        assert c.result(ml.MAV_CMD_DO_SET_MODE, 1, 4) == R.MAV_RESULT_ACCEPTED
    if how in ("armed", "guided_armed", "flying"):
        assert c.result(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1) == R.MAV_RESULT_ACCEPTED
    if how == "flying":
        assert c.result(ml.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == R.MAV_RESULT_ACCEPTED
    if how == "land":
        assert c.result(ml.MAV_CMD_DO_SET_MODE, 1, CopterMode.LAND) == R.MAV_RESULT_ACCEPTED


@pytest.mark.mavlink
@pytest.mark.parametrize(("name", "setup", "command", "params", "expected"), CASES,
                         ids=[case[0] for case in CASES])
def test_command_results(launch, name, setup, command, params, expected) -> None:
    _v, c = launch()
    _setup(c, setup)
    assert c.result(command, *params) == expected
    # a refusal's reason goes out as a STATUSTEXT just before the ack
    assert bool(c.texts) == (expected in (R.MAV_RESULT_DENIED, R.MAV_RESULT_FAILED))


@pytest.mark.mavlink
def test_command_int_reposition_frames(launch) -> None:
    v, c = launch()
    _setup(c, "flying")
    lat, lon = GeoFrame().cell_to_latlon((1, 1))
    x, y = round(lat * 1e7), round(lon * 1e7)

    def send(frame: int, z: float) -> int:
        c.conn.mav.command_int_send(SYSID, 0, frame, ml.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0,
                                    NAN, x, y, z)
        return c.recv("COMMAND_ACK", cond=lambda m: m.command == ml.MAV_CMD_DO_REPOSITION).result

    assert send(ml.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 12.0) == R.MAV_RESULT_ACCEPTED
    assert v.state.target == pytest.approx((-5.0, 5.0, -12.0), abs=0.01)
    assert send(ml.MAV_FRAME_GLOBAL_INT, 290.0 + 8.0) == R.MAV_RESULT_ACCEPTED  # AMSL
    assert v.state.target[2] == pytest.approx(-8.0)
    assert send(ml.MAV_FRAME_LOCAL_NED, 10.0) == R.MAV_RESULT_DENIED


@pytest.mark.mavlink
def test_reposition_change_mode_flag_switches_to_guided(launch) -> None:
    v, c = launch()
    _setup(c, "flying")
    assert c.result(ml.MAV_CMD_DO_SET_MODE, 1, CopterMode.BRAKE) == R.MAV_RESULT_ACCEPTED
    lat, lon = GeoFrame().cell_to_latlon((1, 1))
    args = (-1, 0, 0, NAN, lat, lon, 10)
    assert c.result(ml.MAV_CMD_DO_REPOSITION, *args) == R.MAV_RESULT_FAILED
    args = (-1, ml.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, NAN, lat, lon, 10)
    assert c.result(ml.MAV_CMD_DO_REPOSITION, *args) == R.MAV_RESULT_ACCEPTED
    assert v.state.mode is CopterMode.GUIDED


@pytest.mark.mavlink
def test_set_mode_message_is_acknowledged(launch) -> None:
    v, c = launch()
    c.conn.mav.set_mode_send(SYSID, ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, CopterMode.GUIDED)
    ack = c.recv("COMMAND_ACK", cond=lambda m: m.command == ml.MAVLINK_MSG_ID_SET_MODE)
    assert ack.result == R.MAV_RESULT_ACCEPTED and v.state.mode is CopterMode.GUIDED
    c.conn.mav.set_mode_send(SYSID, ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 55)
    ack = c.recv("COMMAND_ACK", cond=lambda m: m.command == ml.MAVLINK_MSG_ID_SET_MODE)
    assert ack.result == R.MAV_RESULT_DENIED and v.state.mode is CopterMode.GUIDED


@pytest.mark.mavlink
def test_retry_with_confirmation_is_not_executed_twice(launch) -> None:
    cfg = config(lockstep=True)
    v, c = launch(cfg, greet=False)
    c.hello()
    first = c.command(MAV_CMD_TDE_STEP, 1.0, 1)
    assert first.result_param2 == 1000
    again = c.command(MAV_CMD_TDE_STEP, 1.0, 1, conf=1)  # a retry: acknowledged, not re-run
    assert again.result_param2 == 1000 and v.stats.duplicates == 1
    fresh = c.command(MAV_CMD_TDE_STEP, 1.0, 1)  # the same request again, confirmation 0
    assert fresh.result_param2 == 2000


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


# -- position targets, geofence --------------------------------------------------------------------


def _target(c: Client, x: float, y: float, z: float, mask: int = 0x0DF8,
            frame: int = ml.MAV_FRAME_LOCAL_NED) -> None:
    c.conn.mav.set_position_target_local_ned_send(0, SYSID, 0, frame, mask, x, y, z,
                                                  0, 0, 0, 0, 0, 0, 0, 0)


@pytest.mark.mavlink
def test_position_targets_and_their_refusals(launch) -> None:
    v, c = launch()
    _setup(c, "flying")
    _target(c, -10.0, 20.0, -10.0)
    lpn = c.recv("LOCAL_POSITION_NED", 5.0, cond=lambda m: (m.x, m.y, m.z) == (-10, 20, -10))
    assert lpn is not None and v.stats.accepted_targets == 1
    for bad in [(30.0, 0.0, -10.0),  # north of row 0: outside the geofence
                (-10.0, -20.0, -10.0),  # west of column 0
                (-10.0, 20.0, 5.0),  # underground
                (NAN, 0.0, -10.0)]:
        _target(c, *bad)
    _target(c, -10.0, 20.0, -10.0, mask=0x0DC7)  # velocity only: refused
    _target(c, -10.0, 20.0, -10.0, frame=ml.MAV_FRAME_BODY_NED)
    texts = [c.recv("STATUSTEXT") for _ in range(6)]
    assert all(t is not None and t.text.startswith("Target refused") for t in texts)
    assert v.stats.refused_targets == 6 and v.state.target == (-10.0, 20.0, -10.0)


# -- bad input --------------------------------------------------------------------------------


@pytest.mark.mavlink
def test_garbage_bytes_never_crash_the_vehicle(launch) -> None:
    v, c = launch()
    rng = np.random.default_rng(5)
    good = ml.MAVLink_command_long_message(SYSID, 0, ml.MAV_CMD_DO_SET_MODE, 0, 1, 4,
                                           0, 0, 0, 0, 0).pack(c.conn.mav)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    v1 = ml.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(c.conn.mav, force_mavlink1=True)
    payloads = [rng.integers(0, 256, n, dtype=np.uint8).tobytes() for n in (1, 7, 100, 280)]
    payloads += [good[: len(good) // 2], bytes(bad_crc), b"\xfd\xff" + b"\x00" * 3,
                 b"\xfd" * 300, bytes([0xFD, 5, 0x80]) + good[3:], b"\xfe" + v1[1:5], b""]
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    host, port = v.endpoints[0].split(":")[1:]
    try:
        for p in payloads:
            c.conn.write(p)
            stranger.sendto(p + good[:5], (host, int(port)))
            # a valid command straight after the garbage is still understood
            assert c.result(ml.MAV_CMD_DO_SET_MODE, 1, CopterMode.GUIDED) == R.MAV_RESULT_ACCEPTED
    finally:
        stranger.close()
    assert v.stats.malformed > 0 and v.stats.handler_errors == 0


@pytest.mark.mavlink
def test_random_field_values_are_refused_or_accepted_never_crash(launch) -> None:
    v, c = launch()
    rng = np.random.default_rng(11)
    specials = np.array([NAN, math.inf, -math.inf, 0.0, 1.0, -1.0, 1e30, -1e30, 4.0, 21196.0])
    commands = [400, 176, 22, 21, 20, 410, 512, 511, 520, 192, 31010, 999, 0, 65535]
    results = set()
    for i in range(150):
        params = np.where(rng.random(7) < 0.5, rng.choice(specials, 7), rng.normal(0, 100, 7))
        ack = c.command(int(commands[i % len(commands)]), *params, conf=int(rng.integers(0, 3)))
        assert ack is not None, f"no ack for case {i}"
        results.add(ack.result)
    assert results <= {R.MAV_RESULT_ACCEPTED, R.MAV_RESULT_DENIED, R.MAV_RESULT_FAILED,
                       R.MAV_RESULT_UNSUPPORTED}
    assert v.stats.handler_errors == 0


@pytest.mark.mavlink
def test_unknown_messages_are_ignored(launch) -> None:
    v, c = launch()
    c.conn.mav.rc_channels_override_send(SYSID, 1, *([1500] * 8))
    c.conn.mav.request_data_stream_send(SYSID, 1, 0, 4, 1)
    assert c.result(ml.MAV_CMD_DO_SET_MODE, 1, 4) == R.MAV_RESULT_ACCEPTED
    assert v.stats.ignored == 2


# -- signing --------------------------------------------------------------------------------------


@pytest.mark.mavlink
def test_signing_rejects_unsigned_and_wrongly_signed_commands(launch) -> None:
    v, good = launch(config(signing_key=KEY), key=KEY)
    assert good.result(ml.MAV_CMD_DO_SET_MODE, 1, 4) == R.MAV_RESULT_ACCEPTED
    endpoint = client_endpoint(v.endpoints[0])
    for key in (None, hashlib.sha256(b"another key").digest()):
        other = Client(endpoint, key=key, source_system=254)
        try:
            before = v.stats.bad_signature
            assert other.command(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout=0.5) is None
            assert v.stats.bad_signature > before and not v.state.armed
        finally:
            other.close()
    hb = good.recv("HEARTBEAT")
    assert hb.get_signed()
    assert good.result(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1) == R.MAV_RESULT_ACCEPTED


def test_signing_key_text() -> None:
    assert signing_key_from_text("ab" * 32) == bytes([0xAB] * 32)
    assert signing_key_from_text("  secret \n") == hashlib.sha256(b"secret").digest()
    with pytest.raises(VehicleError, match="empty"):
        signing_key_from_text("  ")


# -- failsafe (manual clock: no wall time involved) ------------------------------------------


@pytest.mark.mavlink
def test_failsafe_holds_position_and_reports_it() -> None:
    clock = ManualClock()
    v = Vehicle(config(failsafe_timeout_s=2.0), ["udpin:127.0.0.1:0"], clock)
    c = Client(client_endpoint(v.endpoints[0]))
    try:
        def pump(seconds: float = 0.0) -> None:
            v.wait_input(0.05)
            v.handle_incoming()
            clock.sleep(seconds)
            v.advance_to(clock.now())
            v.check_failsafe()

        def command(*args: float) -> int:
            c.conn.mav.command_long_send(SYSID, 0, int(args[0]), 0,
                                         *(list(args[1:]) + [0.0] * (8 - len(args))))
            pump()
            return c.recv("COMMAND_ACK", cond=lambda m: m.command == int(args[0])).result

        c.hello()
        pump()
        assert command(ml.MAV_CMD_DO_SET_MODE, 1, 4) == 0
        assert command(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        assert command(ml.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == 0
        for _ in range(10):
            pump(0.5)
            c.hello()  # the controller is alive
        lat, lon = GeoFrame().cell_to_latlon((20, 0))
        assert command(ml.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, lat, lon, 10) == 0
        pump(1.0)
        assert v.state.body.velocity[0] < -1.0 and not v.state.failsafe  # flying south
        pump(1.5)  # 2.5 s of silence
        assert v.state.failsafe and v.state.mode is CopterMode.BRAKE
        held = v.state.body.position
        for _ in range(20):
            pump(0.5)
        assert v.state.body.position == held and v.state.body.velocity == (0.0, 0.0, 0.0)
        assert v.stats.failsafes == 1
        assert c.recv("STATUSTEXT", cond=lambda m: m.text.startswith("Failsafe")) is not None
        assert c.recv("HEARTBEAT", cond=lambda m: m.system_status == ml.MAV_STATE_CRITICAL)
        c.hello()
        pump()
        assert not v.state.failsafe and v.state.mode is CopterMode.BRAKE
        pump(1.0)  # the next 1 Hz heartbeat
        assert c.recv("HEARTBEAT", cond=lambda m: m.system_status == ml.MAV_STATE_ACTIVE)
        assert "Controller link regained" in c.texts
    finally:
        c.close()
        v.close()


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


def test_cli_rejects_a_bad_home_cell(capsys) -> None:
    assert main(["--id", "1", "--mavlink", "udpin:127.0.0.1:0", "--home-cell", "70,0"]) == 2
    assert "home_cell" in capsys.readouterr().err


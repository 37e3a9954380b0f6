"""The MAVLink shim of the simulated vehicle, driven by a raw pymavlink client on loopback:
commands and their results, modes, position targets and the geofence, bad input, signing,
the failsafe."""

from __future__ import annotations

import hashlib
import math
import socket
import time

import numpy as np
import pytest

from common.mavlink.geo import GeoFrame
from common.mavlink.protocol import CopterMode
from sim.vehicle.mavlink_vehicle import (
    MAV_CMD_TDE_STEP,
    ManualClock,
    Vehicle,
    VehicleError,
    signing_key_from_text,
)
from sim.vehicle.process import client_endpoint
from tests.vehicle.mavlink_helpers import KEY, NAN, SYSID, Client, R, config, ml

# -- which commands are for this vehicle -----------------------------------------------------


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


def pumper(v: Vehicle, clock: ManualClock):
    """One serving step of ``v`` after ``seconds`` on its manual clock (input, physics,
    failsafe), as :meth:`Vehicle.service` does in real time."""
    def pump(seconds: float = 0.0) -> None:
        v.wait_input(0.05)
        v.handle_incoming()
        clock.sleep(seconds)
        v.advance_to(clock.now())
        v.check_failsafe()

    return pump


@pytest.mark.mavlink
def test_failsafe_holds_position_and_reports_it() -> None:
    clock = ManualClock()
    v = Vehicle(config(failsafe_timeout_s=2.0), ["udpin:127.0.0.1:0"], clock)
    c = Client(client_endpoint(v.endpoints[0]))
    try:
        pump = pumper(v, clock)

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


@pytest.mark.mavlink
def test_failsafe_lets_a_landing_carry_on() -> None:
    clock = ManualClock()
    v = Vehicle(config(failsafe_timeout_s=2.0), ["udpin:127.0.0.1:0"], clock)
    c = Client(client_endpoint(v.endpoints[0]))
    try:
        pump = pumper(v, clock)

        c.hello()
        pump()
        for args in ((ml.MAV_CMD_DO_SET_MODE, 1, 4), (ml.MAV_CMD_COMPONENT_ARM_DISARM, 1),
                     (ml.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10), (ml.MAV_CMD_NAV_LAND,)):
            c.conn.mav.command_long_send(SYSID, 0, args[0], 0,
                                         *(list(args[1:]) + [0.0] * (8 - len(args))))
            pump(0.0 if args[0] != ml.MAV_CMD_NAV_TAKEOFF else 1.9)
            c.hello()
        pump(2.5)  # silence while landing
        assert v.state.failsafe and v.state.mode is CopterMode.LAND
        for _ in range(20):
            pump(0.5)
        assert not v.state.airborne and not v.state.armed  # landed, not hovering in BRAKE
        text = c.recv("STATUSTEXT", cond=lambda m: m.text.startswith("Failsafe"))
        assert text is not None and text.text == "Failsafe: no controller for 2s, continuing LAND"
    finally:
        c.close()
        v.close()


@pytest.mark.mavlink
@pytest.mark.system
def test_wrongly_signed_packets_do_not_flood_the_log(tmp_path) -> None:
    """pymavlink logs "sig mismatch" at INFO for every bad packet; the vehicle keeps that
    logger at WARNING (they are counted in its stats)."""
    from sim.vehicle.process import start_vehicle

    err = tmp_path / "vehicle.err"
    with open(err, "wb") as f:
        vp = start_vehicle(sysid=SYSID, stderr=f, extra_args=["--signing-key", "sesame"])
    bad = Client(vp.endpoint, key=hashlib.sha256(b"wrong").digest())
    watcher = Client(vp.endpoint)  # unsigned: it can read the signed heartbeats
    try:
        watcher.hello()
        for i in range(300):
            bad.hello()
            if i % 50 == 49:
                time.sleep(0.02)  # bursts the vehicle's socket buffer can hold
        time.sleep(0.2)
        watcher.hello()
        assert watcher.recv("HEARTBEAT", 3.0) is not None  # the vehicle got through them
    finally:
        bad.close()
        watcher.close()
        assert vp.stop() == 0
    log = err.read_text()
    assert "sig mismatch" not in log and len(log.splitlines()) < 10
    counted = int(log.split("bad_signature=")[1].split(",")[0])
    assert counted >= 250

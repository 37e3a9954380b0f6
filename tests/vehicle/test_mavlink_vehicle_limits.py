"""The vehicle at the edges of its fixed-width fields and of its own speed: the uint32
clock wraps, the int32 lockstep ack is never exceeded, a value that cannot be encoded is
dropped and counted (never fatal)."""

from __future__ import annotations

import logging
import struct
import threading
import time

import pytest

from common.mavlink.protocol import MAX_LOCKSTEP_MS
from sensor.vehicle_results import VehicleTelemetry
from sensor.vehicle_telemetry import TIME_BOOT_WRAP_MS, absorb_telemetry, unwrap_time_boot_ms
from sim.vehicle import kinematics as kin
from sim.vehicle.mavlink_vehicle import (
    MAV_CMD_TDE_STEP,
    MAX_STEPS_PER_SERVICE,
    ManualClock,
    Vehicle,
)
from sim.vehicle.process import client_endpoint, start_vehicle
from sim.vehicle.telemetry import STREAM_ORDER
from tests.vehicle.mavlink_helpers import SYSID, Client, R, config, ml

pytestmark = pytest.mark.mavlink

# -- the uint32 clock wraps -----------------------------------------------------------------


def test_time_boot_ms_wraps_like_millis_and_telemetry_still_goes_out() -> None:
    """Past 2^32 ms (49.7 days) time_boot_ms starts again from 0 instead of overflowing
    the uint32 field (which killed the vehicle)."""
    v = Vehicle(config(), ["udpin:127.0.0.1:0"], ManualClock())
    c = Client(client_endpoint(v.endpoints[0]))
    try:
        c.hello()
        v.wait_input(1.0)
        v.handle_incoming()
        v.steps = 214_748_365  # x 20 ms = 2^32 + 4 ms
        assert v.time_boot_ms == 4
        for msgid in (ml.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, ml.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                      ml.MAVLINK_MSG_ID_HOME_POSITION):
            assert v.telemetry.send(msgid)
        assert c.recv("GLOBAL_POSITION_INT").time_boot_ms == 4
        assert c.recv("LOCAL_POSITION_NED").time_boot_ms == 4
        assert c.recv("HOME_POSITION").time_usec == (2**32 + 4) * 1000  # uint64: no wrap
        assert sum(v.stats.send_errors.values()) == 0
    finally:
        c.close()
        v.close()


def test_the_sensor_unwraps_time_boot_ms() -> None:
    top = TIME_BOOT_WRAP_MS - 100
    assert unwrap_time_boot_ms(-1, 123) == 123
    assert unwrap_time_boot_ms(top, 50) == TIME_BOOT_WRAP_MS + 50  # wrapped forwards
    assert unwrap_time_boot_ms(TIME_BOOT_WRAP_MS + 50, top) == top  # a late older sample
    assert unwrap_time_boot_ms(3 * TIME_BOOT_WRAP_MS + 10, 20) == 3 * TIME_BOOT_WRAP_MS + 20

    class Lpn:
        x = y = z = vx = vy = vz = 0.0

        def __init__(self, ms: int) -> None:
            self.time_boot_ms = ms

        def get_type(self) -> str:
            return "LOCAL_POSITION_NED"

    t = VehicleTelemetry()
    for ms in (top, TIME_BOOT_WRAP_MS - 20, 180, top):  # the last one arrived late
        absorb_telemetry(t, Lpn(ms), 0.0)
    assert t.time_boot_ms == TIME_BOOT_WRAP_MS + 180  # elapsed time keeps counting


# -- the int32 lockstep ack -------------------------------------------------------------------


def test_a_lockstep_step_past_the_int32_ack_is_denied_with_a_reason(launch) -> None:
    v, c = launch(config(lockstep=True, physics_dt_s=1.0), greet=False)
    c.hello()
    v.steps = MAX_LOCKSTEP_MS // 1000  # 2147483 s: 647 ms short of the int32 limit
    ack = c.command(MAV_CMD_TDE_STEP, 0.0, 1)
    assert ack.result == R.MAV_RESULT_ACCEPTED and ack.result_param2 == 2_147_483_000
    ack = c.command(MAV_CMD_TDE_STEP, 1.0, 2)
    assert ack.result == R.MAV_RESULT_DENIED  # was ACCEPTED with a param2 stuck at 2^31 - 1
    assert v.steps == MAX_LOCKSTEP_MS // 1000  # not stepped
    assert any(t.startswith("TDE_STEP to 2147484000 ms is past") for t in c.texts), c.texts


# -- a value that cannot be encoded is dropped, counted, logged once ------------------------------


def test_an_unencodable_telemetry_message_is_dropped_not_fatal(launch, caplog) -> None:
    """A position beyond GLOBAL_POSITION_INT's int32 millimetres (only reachable by
    bypassing the configuration) loses that message, not the vehicle."""
    caplog.set_level(logging.ERROR, logger="tde.vehicle")
    v, c = launch()
    body = kin.KinematicState(position=(0.0, 0.0, -3e6))
    v.state = kin.CopterState(body=body, mode=kin.CopterMode.GUIDED, armed=True, airborne=True,
                              target=body.position)
    c.drain()
    lpn = c.recv("LOCAL_POSITION_NED", 3.0, cond=lambda m: m.z == -3e6)
    assert lpn is not None  # the other messages still go out
    assert c.recv("GLOBAL_POSITION_INT", 1.0) is None
    assert c.result(ml.MAV_CMD_REQUEST_MESSAGE, ml.MAVLINK_MSG_ID_GLOBAL_POSITION_INT) == 0
    assert v.stats.send_errors["GLOBAL_POSITION_INT"] >= 3
    lines = [r for r in caplog.records if "GLOBAL_POSITION_INT" in r.getMessage()]
    assert len(lines) == 1 and "cannot encode" in lines[0].getMessage()


def test_an_encoding_error_in_a_reply_is_counted_not_fatal(launch, caplog, monkeypatch) -> None:
    caplog.set_level(logging.WARNING, logger="tde.vehicle")
    v, c = launch()

    def broken(mav, index):
        raise struct.error("'H' format requires 0 <= number <= 65535")

    monkeypatch.setattr(v.telemetry, "send_param", broken)
    for _ in range(3):
        c.conn.mav.param_request_read_send(SYSID, 0, b"TDE_MAP_ROWS", -1)
    assert c.result(ml.MAV_CMD_DO_SET_MODE, 1, 4) == R.MAV_RESULT_ACCEPTED  # still serving
    assert v.stats.handler_errors == 3
    assert len([r for r in caplog.records if "PARAM_REQUEST_READ" in r.getMessage()]) == 1


# -- a vehicle that cannot keep up stays responsive ----------------------------------------------


def test_one_service_call_is_bounded_and_the_rest_carried_over(caplog) -> None:
    """A clock far ahead of the physics (a speed-up the vehicle cannot follow): every
    service() call returns within ~50 ms, input is handled on each, the backlog is carried
    to the next call and one warning says simulated time lags."""
    caplog.set_level(logging.WARNING, logger="tde.vehicle")
    clock = ManualClock()
    v = Vehicle(config(), ["udpin:127.0.0.1:0"], clock)
    c = Client(client_endpoint(v.endpoints[0]))
    done = threading.Event()
    try:
        c.hello()
        v.wait_input(1.0)
        v.handle_incoming()
        clock.sleep(1e6)  # 5e7 physics steps due
        durations, answered = [], []

        def serve_a_while() -> None:
            for _ in range(5):
                c.conn.mav.command_long_send(SYSID, 0, ml.MAV_CMD_GET_HOME_POSITION, 0,
                                             0, 0, 0, 0, 0, 0, 0)
                time.sleep(0.01)
                acks = v.stats.acks["MAV_RESULT_ACCEPTED"]
                t0 = time.monotonic()
                v.service()
                durations.append(time.monotonic() - t0)
                answered.append(v.stats.acks["MAV_RESULT_ACCEPTED"] > acks)
            done.set()

        threading.Thread(target=serve_a_while, daemon=True).start()
        assert done.wait(10.0), "service() did not return: its work is unbounded"
        # ~40 ms of work each; unbounded, the 5e7 steps due would take minutes (margins
        # for a loaded shared machine)
        assert max(durations) < 0.5 and all(answered)
        assert 0 < v.steps <= 5 * MAX_STEPS_PER_SERVICE
        assert v.stats.max_lag_s > 0.9e6
        lags = [r for r in caplog.records if "simulated time lags" in r.getMessage()]
        assert len(lags) == 1
    finally:
        c.close()
        v.close()


def test_a_long_lockstep_step_stops_with_the_vehicle() -> None:
    """A maximal TDE_STEP at the finest physics step (3.6 million steps) is cut short when
    the stop event is set, answered FAILED; the serving thread ends at once."""
    v = Vehicle(config(lockstep=True, physics_dt_s=1e-3), ["udpin:127.0.0.1:0"], ManualClock())
    c = Client(client_endpoint(v.endpoints[0]))
    stop = threading.Event()
    thread = threading.Thread(target=v.serve, args=(stop,), daemon=True)
    thread.start()
    try:
        c.hello()
        for msgid in STREAM_ORDER:  # else the telemetry of the steps overflows the socket
            assert c.result(ml.MAV_CMD_SET_MESSAGE_INTERVAL, msgid, -1) == R.MAV_RESULT_ACCEPTED
        c.conn.mav.command_long_send(SYSID, 0, MAV_CMD_TDE_STEP, 0, 3600.0, 1, 0, 0, 0, 0, 0)
        deadline = time.monotonic() + 5.0
        while v.steps == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.2)
        t0 = time.monotonic()
        stop.set()
        thread.join(timeout=5.0)
        assert not thread.is_alive() and time.monotonic() - t0 < 3.0  # whole: tens of seconds
        assert 0 < v.steps < 3_600_000
        ack = c.recv("COMMAND_ACK", 2.0)
        assert ack is not None and ack.result == R.MAV_RESULT_FAILED
    finally:
        stop.set()
        thread.join(timeout=60)
        c.close()
        v.close()


@pytest.mark.system
def test_an_overloaded_vehicle_answers_and_stops_promptly(tmp_path) -> None:
    """10000x real time at a 1 ms step asks for 10^7 steps per second, far more than the
    vehicle can do: commands are still answered at once, SIGTERM still stops it, and its
    log says that simulated time lags."""
    err = tmp_path / "vehicle.err"
    with open(err, "wb") as f:
        vp = start_vehicle(sysid=SYSID, stderr=f,
                           extra_args=["--speedup", "10000", "--physics-dt", "0.001"])
    c = Client(vp.endpoint)
    try:
        c.hello()
        c.fly(100.0)  # airborne: the expensive kind of step
        latencies = []
        for _ in range(4):
            t0 = time.monotonic()
            assert c.result(ml.MAV_CMD_GET_HOME_POSITION, timeout=5.0) == R.MAV_RESULT_ACCEPTED
            latencies.append(time.monotonic() - t0)
            time.sleep(0.5)
        assert max(latencies) < 2.0, latencies  # unbounded work: seconds, growing
    finally:
        c.close()
        t0 = time.monotonic()
        assert vp.stop() == 0
        assert time.monotonic() - t0 < 4.0
    assert "simulated time lags" in err.read_text()

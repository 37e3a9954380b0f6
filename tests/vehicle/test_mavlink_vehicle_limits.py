"""The vehicle at the edges of its fixed-width fields and of its own speed: the uint32
clock wraps, the int32 lockstep ack is never exceeded, a value that cannot be encoded is
dropped and counted (never fatal)."""

from __future__ import annotations

import logging
import struct

import pytest
from vehicle.mavlink_helpers import SYSID, Client, R, config, ml

from sensor.vehicle_results import VehicleTelemetry
from sensor.vehicle_telemetry import TIME_BOOT_WRAP_MS, absorb_telemetry, unwrap_time_boot_ms
from sim.vehicle import kinematics as kin
from sim.vehicle.commands import MAX_LOCKSTEP_MS
from sim.vehicle.mavlink_vehicle import MAV_CMD_TDE_STEP, ManualClock, Vehicle
from sim.vehicle.process import client_endpoint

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

"""A lockstep vehicle whose Sensor went quiet keeps a ground station's link alive.

Lockstep telemetry comes only with TDE_STEP; once its Sensor is done (or waits), a
stepped vehicle says so once and sends HEARTBEAT and GLOBAL_POSITION_INT at
``heartbeat_hz`` in wall time until commands come again.
"""

from __future__ import annotations

import time

import pytest

from common.mavlink import ml
from common.mavlink.protocol import MAV_CMD_TDE_STEP
from sim.vehicle.mavlink_vehicle import IDLE_TEXT, KEEPALIVE_IDLE_S
from tests.vehicle.mavlink_helpers import config


@pytest.mark.mavlink
@pytest.mark.timeout(60)
def test_an_idle_lockstep_vehicle_keeps_sending_and_says_so_once(launch) -> None:
    v, c = launch(config(lockstep=True, heartbeat_hz=2.0), greet=False)
    c.hello()
    assert c.command(ml.MAV_CMD_REQUEST_MESSAGE, ml.MAVLINK_MSG_ID_HEARTBEAT) is not None
    time.sleep(KEEPALIVE_IDLE_S + 0.5)  # never stepped: nothing comes unasked
    c.drain()
    assert c.recv(["HEARTBEAT", "GLOBAL_POSITION_INT"], 0.5) is None
    assert c.command(MAV_CMD_TDE_STEP, 1.0, 1).result == 0
    boot_ms = v.time_boot_ms
    c.drain()
    got: list[str] = []
    deadline = time.monotonic() + KEEPALIVE_IDLE_S + 2.5
    while time.monotonic() < deadline:
        m = c.recv(["HEARTBEAT", "GLOBAL_POSITION_INT", "STATUSTEXT"], 0.2)
        if m is not None:
            got.append(m.get_type())
            if m.get_type() == "GLOBAL_POSITION_INT":
                assert m.time_boot_ms == boot_ms  # simulated time stands still
    assert c.texts.count(IDLE_TEXT) == 1, c.texts
    assert got.count("HEARTBEAT") >= 3 and got.count("GLOBAL_POSITION_INT") >= 3, got
    assert c.command(MAV_CMD_TDE_STEP, 0.0, 2).result == 0  # a command: quiet again
    c.drain()
    time.sleep(1.0)
    assert c.recv(["HEARTBEAT", "GLOBAL_POSITION_INT"], 0.3) is None

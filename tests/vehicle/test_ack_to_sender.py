"""A COMMAND_ACK goes to the peer that sent the command, not to every client of the port.

A ground station attached to a lockstep vehicle's endpoint (the one ``tde launch`` prints)
shares the ``udpin`` port with the Sensor's link; pymavlink would send it every ack of the
Sensor's TDE_STEP commands too. Telemetry still goes to both.
"""

from __future__ import annotations

import pytest

from common.mavlink import ml
from common.mavlink.protocol import MAV_CMD_TDE_STEP
from sim.vehicle.process import client_endpoint
from tests.vehicle.mavlink_helpers import Client, config


@pytest.mark.mavlink
def test_acks_go_to_the_commanding_peer_telemetry_to_every_peer(launch) -> None:
    v, sensor = launch(config(lockstep=True), greet=False)
    gcs = Client(client_endpoint(v.endpoints[0]), source_system=254)
    try:
        sensor.hello()
        gcs.hello()
        assert sensor.command(ml.MAV_CMD_REQUEST_MESSAGE, ml.MAVLINK_MSG_ID_HEARTBEAT) is not None
        for n in range(1, 21):
            ack = sensor.command(MAV_CMD_TDE_STEP, 0.25, n)
            assert ack is not None and ack.result == 0
        got = []
        while (m := gcs.recv(["COMMAND_ACK", "HEARTBEAT", "GLOBAL_POSITION_INT"], 1.0)):
            got.append(m.get_type())
        assert "COMMAND_ACK" not in got and "GLOBAL_POSITION_INT" in got, got
        ack = gcs.command(MAV_CMD_TDE_STEP, 0.25, 100)  # its own command: its own ack
        assert ack is not None and ack.result == 0 and ack.target_system == 254
    finally:
        gcs.close()

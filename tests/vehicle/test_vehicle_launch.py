"""``tde launch --vehicles``: the launcher reads the vehicles' READY lines, so it tells the
user where a ground station attaches to each."""

from __future__ import annotations

import re

import pytest

from common.mission import VehiclesConfig
from sim.launch import Launch
from tests.vehicle.mavlink_helpers import Client, ml

pytestmark = [pytest.mark.mavlink, pytest.mark.system]


def test_start_vehicles_says_where_a_ground_station_attaches(tmp_path, capsys) -> None:
    launch = Launch(mission_args=[], workdir=tmp_path, sensor_ids=[1, 2])
    try:
        endpoints = launch.start_vehicles({1: (3, 4), 2: (5, 6)}, (16, 16), VehiclesConfig())
        err = capsys.readouterr().err
        lines = [x for x in err.splitlines() if x.startswith("launch INFO vehicle for Sensor")]
        assert len(lines) == 2
        for sid, line in zip((1, 2), lines, strict=True):
            m = re.fullmatch(rf"launch INFO vehicle for Sensor {sid}: attach a ground station "
                             rf"with (udpout:127\.0\.0\.1:\d+) \(vehicle log (.*)\)", line)
            assert m is not None, line
            assert m.group(1) == endpoints[sid]
            assert m.group(2) == str(tmp_path / "logs" / f"vehicle{sid}.log")
        # the endpoint works: a ground station there hears vehicle 2 (lockstep: on request)
        c = Client(endpoints[2])
        try:
            c.conn.mav.command_long_send(2, 0, ml.MAV_CMD_REQUEST_MESSAGE, 0,
                                         ml.MAVLINK_MSG_ID_HEARTBEAT, 0, 0, 0, 0, 0, 0)
            hb = c.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=5.0)
            assert hb is not None and hb.get_srcSystem() == 2
        finally:
            c.close()
    finally:
        launch.stop()

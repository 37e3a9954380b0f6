"""The mission protocol against a vehicle that stores no missions: every request gets
its answer (a ground station's ``wp list`` used to wait forever)."""

from __future__ import annotations

import pytest

from tests.vehicle.mavlink_helpers import SYSID, ml

pytestmark = pytest.mark.mavlink


@pytest.mark.parametrize("mission_type", [ml.MAV_MISSION_TYPE_MISSION, ml.MAV_MISSION_TYPE_FENCE,
                                          ml.MAV_MISSION_TYPE_RALLY])
def test_the_mission_list_is_empty(launch, mission_type) -> None:
    _, c = launch()
    c.drain()
    c.conn.mav.mission_request_list_send(SYSID, 0, mission_type)
    count = c.recv("MISSION_COUNT")
    assert count is not None and count.count == 0 and count.mission_type == mission_type
    assert (count.target_system, count.target_component) == (255, 190)
    c.conn.mav.mission_request_int_send(SYSID, 0, 0, mission_type)
    ack = c.recv("MISSION_ACK")
    assert ack.type == ml.MAV_MISSION_INVALID_SEQUENCE and ack.mission_type == mission_type


def test_an_upload_is_refused_with_a_reason(launch) -> None:
    v, c = launch()
    for send in (lambda: c.conn.mav.mission_count_send(SYSID, 0, 3),
                 lambda: c.conn.mav.mission_item_int_send(
                     SYSID, 0, 0, ml.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, ml.MAV_CMD_NAV_WAYPOINT,
                     0, 1, 0, 0, 0, 0, 337756000, -843963000, 10),
                 lambda: c.conn.mav.mission_item_send(
                     SYSID, 0, 0, ml.MAV_FRAME_GLOBAL_RELATIVE_ALT, ml.MAV_CMD_NAV_WAYPOINT,
                     0, 1, 0, 0, 0, 0, 33.7756, -84.3963, 10)):
        c.drain()
        send()
        ack = c.recv("MISSION_ACK")
        assert ack is not None and ack.type == ml.MAV_MISSION_UNSUPPORTED
        assert c.texts and c.texts[0].startswith("Missions are not supported")
    assert v.stats.mission_acks["MAV_MISSION_UNSUPPORTED"] == 3 and v.stats.ignored == 0


def test_clearing_the_empty_mission_succeeds(launch) -> None:
    _, c = launch()
    c.drain()
    c.conn.mav.mission_clear_all_send(SYSID, 0)
    assert c.recv("MISSION_ACK").type == ml.MAV_MISSION_ACCEPTED


def test_mission_requests_for_another_system_are_ignored(launch) -> None:
    v, c = launch()
    c.drain()
    c.conn.mav.mission_request_list_send(SYSID + 1, 0)
    assert c.recv("MISSION_COUNT", 0.5) is None and v.stats.not_for_me == 1

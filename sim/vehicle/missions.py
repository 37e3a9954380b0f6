"""The MAVLink mission protocol, answered by a vehicle that stores no missions.

The simulated vehicle is flown with GUIDED targets (DO_REPOSITION,
SET_POSITION_TARGET_LOCAL_NED), not with uploaded missions, but a ground station asks for
the mission on connect (MAVProxy's ``wp list``) and would wait forever without an answer:
:class:`MissionProtocol` answers as an empty store that refuses uploads, for every
``mission_type`` (``docs/vehicle.md``, "The MAVLink interface").
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from common.mavlink import ml
from sim.vehicle.vehicle_view import VehicleView

UNSUPPORTED_TEXT = ("Missions are not supported: fly GUIDED targets "
                    "(DO_REPOSITION, SET_POSITION_TARGET_LOCAL_NED)")


class MissionProtocol:
    """Answers to the mission protocol, for every ``mission_type`` (mission, fence, rally).

    * MISSION_REQUEST_LIST -> MISSION_COUNT with ``count = 0`` (nothing stored);
    * MISSION_REQUEST / MISSION_REQUEST_INT -> MISSION_ACK MAV_MISSION_INVALID_SEQUENCE
      (there is no item to send);
    * MISSION_CLEAR_ALL -> MISSION_ACK MAV_MISSION_ACCEPTED (the stored mission is empty,
      so clearing it succeeds);
    * MISSION_COUNT (the start of an upload), MISSION_ITEM, MISSION_ITEM_INT -> MISSION_ACK
      MAV_MISSION_UNSUPPORTED and a STATUSTEXT saying that missions are not supported and
      GUIDED targets are.

    Replies go back on the endpoint the request came in on, addressed to its sender.
    ``for_me(system, component)`` says whether a message is addressed to this vehicle (and
    counts it when it is not).
    """

    def __init__(self, vehicle: VehicleView, for_me: Callable[[int, int], bool]) -> None:
        self.v = vehicle
        self._for_me = for_me

    def handlers(self) -> dict[str, Callable[[Any, Any], None]]:
        """Message type -> handler ``(conn, msg)``."""
        return {
            "MISSION_REQUEST_LIST": self._request_list,
            "MISSION_REQUEST": self._request_item,
            "MISSION_REQUEST_INT": self._request_item,
            "MISSION_CLEAR_ALL": self._clear_all,
            "MISSION_COUNT": self._upload,
            "MISSION_ITEM": self._upload,
            "MISSION_ITEM_INT": self._upload,
        }

    def _request_list(self, conn: Any, msg: Any) -> None:
        if self._for_me(msg.target_system, msg.target_component):
            src, kind = _source(msg), _mission_type(msg)
            self.v.send_guarded(conn.mav, lambda mav: mav.mission_count_send(
                src[0], src[1], 0, kind), "MISSION_COUNT")

    def _request_item(self, conn: Any, msg: Any) -> None:
        if self._for_me(msg.target_system, msg.target_component):
            self._ack(conn, msg, ml.MAV_MISSION_INVALID_SEQUENCE)

    def _clear_all(self, conn: Any, msg: Any) -> None:
        if self._for_me(msg.target_system, msg.target_component):
            self._ack(conn, msg, ml.MAV_MISSION_ACCEPTED)

    def _upload(self, conn: Any, msg: Any) -> None:
        if self._for_me(msg.target_system, msg.target_component):
            self.v.statustext(ml.MAV_SEVERITY_WARNING, UNSUPPORTED_TEXT)
            self._ack(conn, msg, ml.MAV_MISSION_UNSUPPORTED)

    def _ack(self, conn: Any, msg: Any, result: int) -> None:
        src, kind = _source(msg), _mission_type(msg)
        # counted before it goes out: a peer that has the ACK finds it counted
        self.v.stats.mission_acks[ml.enums["MAV_MISSION_RESULT"][result].name] += 1
        self.v.send_guarded(conn.mav, lambda mav: mav.mission_ack_send(
            src[0], src[1], result, kind), "MISSION_ACK")


def _source(msg: Any) -> tuple[int, int]:
    return msg.get_srcSystem(), msg.get_srcComponent()


def _mission_type(msg: Any) -> int:
    """The request's ``mission_type`` (a MAVLink 2 extension; 0 = mission when absent)."""
    return int(getattr(msg, "mission_type", 0) or 0)

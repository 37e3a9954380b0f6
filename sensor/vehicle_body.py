"""The Sensor's vehicle as its body: a MAVLink copter flown cell by cell (lockstep or not).

:class:`VehicleBody` senses at the cell the telemetry gives and moves by one setpoint;
:func:`fly_vehicle` connects and takes off, :func:`land_vehicle` lands and closes.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from common.errors import TdeError
from common.grid import Cell
from common.mission import Mission
from common.world import BodyError, World

log = logging.getLogger("tde.sensor")


class VehicleBody:
    """A Sensor body that flies a MAVLink copter: position from telemetry, one setpoint a move.

    ``link`` is a connected :class:`~sensor.vehicle_link.VehicleLink` whose GeoFrame
    matches the map; ``move_timeout_s`` is vehicle seconds per cell of a move
    (:meth:`move_timeout`). A move not REACHED is counted and logged; the next round
    senses wherever the telemetry then says the vehicle is.
    """

    def __init__(self, link: Any, world: World, *, move_timeout_s: float = 30.0) -> None:
        self.link = link
        self.world = world
        self.move_timeout_s = move_timeout_s
        self.moves = 0
        self.missed = 0
        self.trajectory: list[Cell] = []

    def position(self) -> Cell:
        cell = self.link.position_cell()
        if not self.trajectory or self.trajectory[-1] != cell:
            self.trajectory.append(cell)
        return cell

    def sense(self, position: Cell) -> np.ndarray:
        return self.world.sensor_window(position)  # BodyError: the view does not fit

    def move_timeout(self, target: Cell) -> float:
        """Vehicle seconds allowed to reach ``target``: ``move_timeout_s`` per cell of the
        move from the cell last read (at least one cell)."""
        here = self.trajectory[-1] if self.trajectory else target
        cells = abs(target[0] - here[0]) + abs(target[1] - here[1])
        return self.move_timeout_s * max(1, cells)

    def move_to(self, target: Cell) -> None:
        res = self.link.goto_cell(target, timeout=self.move_timeout(target))
        self.moves += 1
        if not res.reached:
            self.missed += 1
            log.warning("sensor vehicle %d: move to %s %s (%s), at %s", self.link.sysid, target,
                        res.outcome.value, res.detail, res.position)

    def report(self) -> dict[str, Any]:
        return {"moves": self.moves, "missed": self.missed,
                "bad_packets": int(getattr(self.link, "bad_packets", 0))}


def fly_vehicle(endpoint: str, mission: Mission, sensor_id: int, world: World,
                start: Cell, *, signing_key: bytes | None = None) -> tuple[Any, VehicleBody]:
    """Connect to the Sensor's vehicle (home = its start cell), take off, wrap it as a body;
    ``signing_key`` (32 bytes) signs every MAVLink 2 message to a vehicle that needs it.

    Returns the connected :class:`~sensor.vehicle_link.VehicleLink` (land it with
    :func:`land_vehicle`) and the body; raises a TdeError if the vehicle cannot fly.
    """
    from sensor.vehicle_link import VehicleLink

    v = mission.vehicles
    geo = mission.vehicle_geo(start)
    link = VehicleLink(endpoint, sysid=sensor_id, geo=geo, lockstep=v.lockstep,
                       lockstep_step_s=v.lockstep_step_s, signing_key=signing_key)
    link.connect()
    try:
        res = link.start_flight(v.altitude_m)
        if res.reached and link.position_cell() != start:
            res = link.goto_cell(start, timeout=10 * v.move_timeout_s)
        if not res.reached:
            raise BodyError(f"vehicle {sensor_id}: cannot fly to its start {start}: "
                            f"{res.outcome.value} {res.detail}")
    except BaseException:
        link.close()
        raise
    return link, VehicleBody(link, world, move_timeout_s=v.move_timeout_s)


def land_vehicle(link: Any) -> None:
    """Land (best effort: a failure is logged) and close the link."""
    try:
        link.land()
    except TdeError as e:
        log.warning("vehicle %d: landing failed: %s", link.sysid, e)
    finally:
        link.close()

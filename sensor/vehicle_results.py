"""Errors and results of the Sensor's MAVLink client (:mod:`sensor.vehicle_link`)."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from common.errors import TdeError
from common.grid import Cell
from common.mavlink import ml
from common.mavlink.protocol import MAV_CMD_TDE_STEP


class VehicleLinkError(TdeError, RuntimeError):
    """The vehicle could not be reached or refused what it was asked."""


class HeartbeatTimeoutError(VehicleLinkError):
    """No heartbeat from the vehicle within the timeout."""


class TelemetryLostError(VehicleLinkError):
    """No position telemetry (yet, or any more)."""


class HomeMismatchError(VehicleLinkError):
    """The vehicle's home position is not the one the link's GeoFrame expects."""


def _name(enum_name: str, value: int) -> str:
    entry = ml.enums[enum_name].get(value)
    return entry.name if entry is not None else f"{enum_name} {value}"


class CommandTimeoutError(VehicleLinkError):
    def __init__(self, command: int, attempts: int, hint: str = "") -> None:
        self.command = command
        name = "TDE_STEP" if command == MAV_CMD_TDE_STEP else _name("MAV_CMD", command)
        super().__init__(f"no COMMAND_ACK for {name} after {attempts} attempts{hint}")


def signing_hint(*, have_key: bool, vehicle_signs: bool, bad_packets: int,
                 silent: bool) -> str:
    """Why a vehicle may not answer, as far as signing goes ('' when nothing points to
    it): ``vehicle_signs`` when a signed message came from it, ``bad_packets`` failed the
    link's signature check, ``silent`` when nothing at all was heard (a signed vehicle in
    lockstep sends nothing to a link it ignores)."""
    if not have_key and (vehicle_signs or silent):
        who = "the vehicle signs its messages, so it" if vehicle_signs else \
            "if the vehicle signs its link, it"
        return (f"; {who} ignores unsigned requests: give the link its key "
                f"(tde sensor --vehicle-signing-key-file)")
    if have_key and bad_packets:
        return f"; {bad_packets} packets failed the signature check: is it the vehicle's key?"
    return ""


class CommandRejectedError(VehicleLinkError):
    """The COMMAND_ACK was not ACCEPTED; ``result_name`` is e.g. ``MAV_RESULT_DENIED``."""

    def __init__(self, command: int, result: int, text: str = "") -> None:
        self.command, self.result = command, result
        self.result_name = _name("MAV_RESULT", result)
        name = "TDE_STEP" if command == MAV_CMD_TDE_STEP else _name("MAV_CMD", command)
        super().__init__(f"{name} refused with {self.result_name}" + (f": {text}" if text else ""))


class MoveOutcome(enum.Enum):
    REACHED = "reached"
    TIMEOUT = "timeout"
    REFUSED = "refused"
    LINK_LOST = "link_lost"


@dataclass(frozen=True)
class MoveResult:
    """What became of one move: ``position`` is the cell the telemetry reports (None if
    there never was any), ``elapsed`` the vehicle seconds the move took."""

    outcome: MoveOutcome
    target: Cell
    position: Cell | None
    elapsed: float
    detail: str = ""

    @property
    def reached(self) -> bool:
        return self.outcome is MoveOutcome.REACHED


@dataclass
class VehicleTelemetry:
    """The latest telemetry heard from the vehicle (NED metres, m/s, vehicle ms)."""

    time_boot_ms: int = -1  # unwrapped past 2^32 ms (sensor.vehicle_telemetry)
    ned: tuple[float, float, float] | None = None
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    lat_lon: tuple[float, float] | None = None
    relative_alt_m: float | None = None
    mode: int | None = None
    armed: bool = False
    system_status: int | None = None
    position_samples: int = 0
    last_position_wall: float = -math.inf

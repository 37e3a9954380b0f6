"""The wire-level constants both ends of tde's MAVLink link agree on: the lockstep command
(``MAV_CMD_TDE_STEP``) and the latest clock it may reach, and the ArduPilot Copter flight
modes (:class:`CopterMode`) the vehicle flies and the Sensor's client asks for.

Pure: no pymavlink, no I/O.
"""

from __future__ import annotations

import enum

#: Lockstep time advance: COMMAND_LONG param1 = simulated seconds (rounded to whole steps).
MAV_CMD_TDE_STEP = 31010  # MAV_CMD_USER_1
#: Latest lockstep clock, ms: TDE_STEP's ack carries time_boot_ms in the int32
#: ``result_param2`` (24.8 simulated days); a step past it is DENIED.
MAX_LOCKSTEP_MS = 2**31 - 1


class CopterMode(enum.IntEnum):
    """ArduPilot Copter custom mode numbers (the HEARTBEAT ``custom_mode``) tde supports."""

    STABILIZE = 0
    GUIDED = 4
    LOITER = 5
    RTL = 6
    LAND = 9
    BRAKE = 17

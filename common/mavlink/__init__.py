"""The MAVLink 2 pieces shared by the simulated vehicle (:mod:`sim.vehicle`) and the Sensor's
client (:mod:`sensor.vehicle_link`): the grid <-> latitude/longitude frame (:mod:`.geo`), the
wire constants (:mod:`.protocol`) and the endpoint and signing-key syntax (:mod:`.endpoints`).

``from common.mavlink import ml, mavutil`` is how tde imports pymavlink: MAVLINK20 is set
here, before the import, so every connection speaks MAVLink 2. pymavlink is only imported
when ``ml`` or ``mavutil`` is first asked for, so the submodules above stay transport-free.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any

os.environ["MAVLINK20"] = "1"  # must precede the pymavlink import

if TYPE_CHECKING:
    from pymavlink import mavutil

    ml: Any = mavutil.mavlink

__all__ = ["mavutil", "ml"]


def __getattr__(name: str) -> Any:
    """``ml`` (the MAVLink 2 dialect module) and ``mavutil``, importing pymavlink once."""
    if name not in __all__:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from pymavlink import mavutil

    globals().update(mavutil=mavutil, ml=mavutil.mavlink)
    return globals()[name]

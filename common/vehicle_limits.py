"""The bounds and defaults of a simulated vehicle's settings, shared below the simulator.

:mod:`sim.vehicle.config` enforces them on every vehicle; the mission's ``[vehicles]``
table (:mod:`common.mission.tables`) is checked against them and against the defaults of
the vehicles ``tde launch`` starts, without importing the simulator. Pure constants.
"""

from __future__ import annotations

#: Physics step bounds, simulated seconds. Below 1 ms a point mass gains nothing (ArduPilot
#: Copter's main loop runs at 400 Hz) and a real-time vehicle only falls behind.
MIN_PHYSICS_DT_S = 1e-3
MAX_PHYSICS_DT_S = 1.0
#: Slowest message rate, Hz of simulated time (one message every ~17 simulated minutes).
MIN_RATE_HZ = 1e-3
#: Highest altitude fence above home, metres (with the home altitude bound of
#: :mod:`common.mavlink.geo`, altitudes stay far inside MAVLink's int32 millimetres).
MAX_ALT_M = 10_000.0
#: Largest single lockstep advance (TDE_STEP param1), simulated seconds.
MAX_STEP_S = 3600.0
#: Largest speed-up of a real-time vehicle (simulated seconds per wall second). Beyond it
#: the vehicle only lags (see ``Vehicle.service``); lockstep runs as fast as it can anyway.
MAX_SPEEDUP = 10_000.0

#: A vehicle's default physics step (simulated seconds) and altitude fence (metres above
#: home): :class:`sim.vehicle.config.VehicleConfig`'s and ``tde vehicle``'s.
DEFAULT_PHYSICS_DT_S = 0.02
DEFAULT_MAX_ALT_M = 120.0

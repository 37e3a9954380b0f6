"""Simulated multicopters for tde, flown over MAVLink 2 like ArduPilot Copter SITL.

Modules: :mod:`~sim.vehicle.kinematics` (point-mass kinematics and flight modes, pure),
:mod:`~sim.vehicle.config` (VehicleConfig and its bounds),
:mod:`~sim.vehicle.mavlink_vehicle` (the MAVLink shim: the serving loop),
:mod:`~sim.vehicle.clocks` and :mod:`~sim.vehicle.links` (its clocks and endpoints),
:mod:`~sim.vehicle.commands`, :mod:`~sim.vehicle.missions` and :mod:`~sim.vehicle.telemetry`
(what it accepts and sends, seeing it through :mod:`~sim.vehicle.vehicle_view`),
:mod:`~sim.vehicle.process` (start a vehicle as a subprocess),
:mod:`~sim.vehicle.cli` (``tde vehicle``). What the vehicle shares with the Sensor's client
(the grid <-> lat/lon frame, wire constants, endpoints, signing key) is in
:mod:`common.mavlink`. See ``docs/vehicle.md``.
"""

"""Tests of the simulated vehicle (sim/vehicle/) and the Sensor's MAVLink link."""

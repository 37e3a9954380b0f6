"""What a simulated vehicle is configured with, validated: :class:`VehicleConfig` and the
bounds of its settings (physics step, rates, altitude fence, lockstep step, speed-up). Every
bad value raises :class:`VehicleError` naming the field; the endpoint syntax and the signing
key are checked in :mod:`common.mavlink.endpoints`, shared with the Sensor's client. The
bounds themselves are :mod:`common.vehicle_limits` (the mission file is checked against
them too).

Pure (no pymavlink, no I/O); :mod:`sim.vehicle.mavlink_vehicle`, which opens the
endpoints and serves them, re-exports the configuration and the endpoint checks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from common.mavlink.endpoints import VehicleError
from common.mavlink.geo import GeoFrame
from common.vehicle_limits import (
    DEFAULT_MAX_ALT_M,
    DEFAULT_PHYSICS_DT_S,
    MAX_ALT_M,
    MAX_PHYSICS_DT_S,
    MAX_SPEEDUP,
    MIN_PHYSICS_DT_S,
    MIN_RATE_HZ,
)
from sim.vehicle import kinematics as kin


@dataclass(frozen=True, kw_only=True)
class VehicleConfig:
    """Everything a vehicle needs besides its endpoints and clock.

    Rates are in Hz of simulated time (at least :data:`MIN_RATE_HZ`; at most one message
    per physics step goes out); ``physics_dt_s`` is the physics step in simulated seconds,
    in [:data:`MIN_PHYSICS_DT_S`, :data:`MAX_PHYSICS_DT_S`]; ``failsafe_timeout_s`` is in
    wall seconds (None: no failsafe); ``max_alt_m`` is the altitude fence above home, metres,
    in (0, :data:`MAX_ALT_M`]."""

    sysid: int = 1
    compid: int = 1
    geo: GeoFrame = field(default_factory=GeoFrame)
    limits: kin.KinematicLimits = field(default_factory=kin.KinematicLimits)
    physics_dt_s: float = DEFAULT_PHYSICS_DT_S
    telemetry_hz: float = 5.0
    heartbeat_hz: float = 1.0
    failsafe_timeout_s: float | None = 3.0
    lockstep: bool = False
    max_alt_m: float = DEFAULT_MAX_ALT_M
    signing_key: bytes | None = None

    def __post_init__(self) -> None:
        for name, lo, hi in (("sysid", 1, 255), ("compid", 1, 255)):
            v = getattr(self, name)
            if not (isinstance(v, int) and lo <= v <= hi):
                raise VehicleError(f"{name} must be an integer in [{lo}, {hi}], got {v!r}")
        # (name, unit, lowest, highest); a lowest of 0 means "> 0"
        bounds = [("physics_dt_s", "s", MIN_PHYSICS_DT_S, MAX_PHYSICS_DT_S),
                  ("telemetry_hz", "Hz", MIN_RATE_HZ, math.inf),
                  ("heartbeat_hz", "Hz", MIN_RATE_HZ, math.inf),
                  ("max_alt_m", "m", 0.0, MAX_ALT_M)]
        if self.failsafe_timeout_s is not None:
            bounds.append(("failsafe_timeout_s", "s", 0.0, math.inf))
        for name, unit, lo, hi in bounds:
            v = getattr(self, name)
            ok = isinstance(v, int | float) and math.isfinite(v) and (v >= lo if lo else v > 0)
            if not (ok and v <= hi):
                raise VehicleError(f"{name} must be {_range_text(lo, hi, unit)}, got {v!r}")
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise VehicleError(f"signing_key must be 32 bytes, got {len(self.signing_key)}")

    def interval_steps(self, hz: float) -> int:
        """Physics steps between two messages sent at ``hz`` (at least one)."""
        return max(1, round(1.0 / (hz * self.physics_dt_s)))


def _range_text(lo: float, hi: float, unit: str) -> str:
    if not math.isfinite(hi):
        return f"a number of {unit} >= {lo:g}" if lo else f"a positive number of {unit}"
    return f"a number of {unit} in [{lo:g}, {hi:g}]" if lo else \
        f"a positive number of {unit} (at most {hi:g})"


def check_speedup(factor: float) -> float:
    """A real-time speed-up factor in (0, :data:`MAX_SPEEDUP`] (VehicleError naming
    ``speedup`` otherwise)."""
    ok = isinstance(factor, int | float) and not isinstance(factor, bool) \
        and math.isfinite(factor) and 0 < factor <= MAX_SPEEDUP
    if not ok:
        raise VehicleError(f"speedup must be a positive number of simulated seconds per wall "
                           f"second (at most {MAX_SPEEDUP:g}), got {factor!r}")
    return float(factor)

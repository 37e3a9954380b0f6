"""The vehicle's clocks: simulated time, sped up (:class:`WallClock`) or moved by hand
(:class:`ManualClock`, tests). Every time here is in simulated seconds except where a
docstring says wall seconds."""

from __future__ import annotations

import time
from typing import Protocol

from sim.vehicle.config import check_speedup


class Clock(Protocol):
    """Simulated time source. ``now()`` and ``sleep()`` are in simulated seconds;
    ``factor`` is simulated seconds per wall second."""

    factor: float

    def now(self) -> float: ...

    def sleep(self, seconds: float) -> None: ...


class WallClock:
    """Real time sped up: ``now() = factor * (wall seconds since creation)``; ``factor`` is
    simulated seconds per wall second, in (0, :data:`~common.vehicle_limits.MAX_SPEEDUP`]."""

    def __init__(self, factor: float = 1.0) -> None:
        self.factor = check_speedup(factor)
        self._t0 = time.monotonic()

    def now(self) -> float:
        return self.factor * (time.monotonic() - self._t0)

    def sleep(self, seconds: float) -> None:
        time.sleep(max(0.0, seconds) / self.factor)


class ManualClock:
    """A clock that only moves when told to (tests): ``sleep`` advances it at once."""

    def __init__(self, start: float = 0.0, factor: float = 1.0) -> None:
        self.factor = float(factor)
        self._t = float(start)

    def now(self) -> float:
        return self._t

    def sleep(self, seconds: float) -> None:
        self._t += max(0.0, seconds)

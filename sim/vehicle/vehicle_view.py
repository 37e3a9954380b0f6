"""What the message handlers see of the vehicle that owns them: :class:`VehicleView`.

:class:`sim.vehicle.mavlink_vehicle.Vehicle` hands itself to its
:class:`~sim.vehicle.telemetry.Telemetry`, :class:`~sim.vehicle.commands.CommandHandler`
and :class:`~sim.vehicle.missions.MissionProtocol`; they use it through this protocol, so
they do not import the module that imports them. :class:`VehicleStats` (the vehicle's
counters) lives here for the same reason.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from sim.vehicle import kinematics as kin
from sim.vehicle.clocks import Clock
from sim.vehicle.config import VehicleConfig


@dataclass
class VehicleStats:
    """Counters the vehicle keeps of what it heard and what it refused."""

    messages: int = 0
    malformed: int = 0
    bad_signature: int = 0
    ignored: int = 0
    not_for_me: int = 0
    duplicates: int = 0
    handler_errors: int = 0
    refused_targets: int = 0
    accepted_targets: int = 0
    failsafes: int = 0
    #: Largest lag of the physics behind the real-time clock, simulated seconds.
    max_lag_s: float = 0.0
    acks: Counter[str] = field(default_factory=Counter)
    mission_acks: Counter[str] = field(default_factory=Counter)
    #: Messages dropped because a value did not fit its field, per message type.
    send_errors: Counter[str] = field(default_factory=Counter)


class VehicleView(Protocol):
    """The vehicle's state, counters and senders, as the message handlers use them."""

    config: VehicleConfig
    clock: Clock
    state: kin.CopterState
    stats: VehicleStats
    #: Physics steps done since start.
    steps: int
    #: The address of the message being handled (UDP), where its answers go.
    sender: Any

    @property
    def sim_time_s(self) -> float: ...

    @property
    def time_boot_ms(self) -> int: ...

    def broadcast(self, send: Callable[[Any], None], name: str) -> None: ...

    def send_guarded(self, mav: Any, send: Callable[[Any], None], name: str) -> bool: ...

    def statustext(self, severity: int, text: str) -> None: ...

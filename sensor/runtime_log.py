"""What a Sensor process says about its mission (the log lines of :mod:`sensor.runtime`):
its first contact with the Actor, its progress, and, when it gives up on the Actor, what
it waited for and where it looked."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

from common.messages import ACTOR_PRESENCE_KEY

log = logging.getLogger("tde.sensor")

#: Rounds between two progress lines (``tde sensor --progress-every``).
PROGRESS_EVERY = 20


def gave_up(actor_seen: bool, limit: float, dialled: Sequence[str]) -> str:
    """Why a Sensor stops without its Actor: ``no Actor for 60.0 s (presence token l/a;
    dialling tcp/10.0.0.1:7447)``, or ``the Actor has been gone for ...``."""
    what = "the Actor has been gone" if actor_seen else "no Actor"
    where = f"; dialling {', '.join(dialled)}" if dialled else ""
    return f"{what} for {limit:.1f} s (presence token {ACTOR_PRESENCE_KEY}{where})"


def note_round(sid: int, rounds: Sequence[Any], every: int) -> None:
    """Log the first round answered (first contact with the Actor) and every ``every``-th
    (``rounds``: the report's :class:`~sensor.runtime.SensorRound` list so far)."""
    n, last = len(rounds), rounds[-1]
    if n == 1:
        log.info("sensor %d: first plan received from the Actor, round %d answered", sid,
                 last.t)
    elif every > 0 and n % every == 0:
        log.info("sensor %d: %d rounds answered, the last round %d at (%d, %d)", sid, n,
                 last.t, *last.position)

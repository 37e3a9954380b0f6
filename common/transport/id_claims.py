"""One live Sensor per id: the claim a Sensor makes and the Actor's refusal of a second.

A Sensor's presence token ``l/s/<id>`` cannot tell two holders apart (Zenoh merges tokens
with one key, and a Sensor dialling only the Actor does not see the other Sensors' tokens),
so every Sensor also holds an instance token ``l/s/<id>/<nonce>`` (a random nonce of its
own) and listens on ``r/<id>/<nonce>``. :func:`claim_id` refuses at once when the id's
token is already in the Sensor's own view; otherwise the Actor's :class:`ClaimWatch`
sees the second instance of a held id and publishes the refusal on its key, which the
Sensor raises as :class:`SensorIdTakenError` before it handles another plan
(``docs/runtime.md``, "Safety nets").
"""

from __future__ import annotations

import secrets

from common.errors import TdeError
from common.messages import PRESENCE_PREFIX, SENSOR_KEY_PREFIX, sensor_presence_key
from common.transport.bus import Bus, Inbox

#: Every Sensor token: ``l/s/<id>`` (presence) and ``l/s/<id>/<nonce>`` (instance).
SENSOR_TOKENS_EXPR = f"{PRESENCE_PREFIX}/{SENSOR_KEY_PREFIX}/**"
REFUSAL_PREFIX = "r"


class SensorIdTakenError(TdeError):
    """Another live Sensor holds this id; the text names it."""

    def __init__(self, sensor_id: int) -> None:
        super().__init__(f"--id {sensor_id}: another Sensor holds Sensor id {sensor_id} "
                         f"(its presence token l/s/{sensor_id} is alive); refusing to start")
        self.sensor_id = sensor_id


def instance_key(sensor_id: int, nonce: str) -> str:
    return f"{sensor_presence_key(sensor_id)}/{nonce}"


def refusal_key(sensor_id: int, nonce: str) -> str:
    return f"{REFUSAL_PREFIX}/{sensor_id}/{nonce}"


def parse_instance(key: str) -> tuple[int, str] | None:
    """``(id, nonce)`` of an instance token key, else None (the presence token included)."""
    parts = key.split("/")
    if len(parts) != 4 or parts[:2] != [PRESENCE_PREFIX, SENSOR_KEY_PREFIX]:
        return None
    if not (parts[2].isascii() and parts[2].isdigit()):
        return None
    return int(parts[2]), parts[3]


TAKEN, OK = b"taken", b"ok"


class Claim:
    """A Sensor's claim: refused (the Actor said ``taken``) it answers no plan; if the Actor
    says ``ok`` within ``grace_s`` (the holder's token went: a restart within its
    predecessor's lease) it carries on, else :meth:`holds` raises :class:`SensorIdTakenError`."""

    def __init__(self, sensor_id: int, refusals: Inbox, grace_s: float) -> None:
        self.sensor_id = sensor_id
        self.refusals = refusals
        self.grace_s = grace_s
        self.refused_since: float | None = None

    def holds(self, now: float) -> bool:
        for msg in self.refusals.drain():
            if msg.payload == OK:
                self.refused_since = None
            elif self.refused_since is None:
                self.refused_since = now
        if self.refused_since is None:
            return True
        if now - self.refused_since > self.grace_s:
            raise SensorIdTakenError(self.sensor_id)
        return False


def claim_id(bus: Bus, sensor_id: int, grace_s: float = 3.0) -> Claim:
    """Claim ``sensor_id`` on ``bus``: refuse if its token is alive, else subscribe to the
    Actor's answer and declare the instance and presence tokens."""
    if bus.alive(sensor_presence_key(sensor_id)):
        raise SensorIdTakenError(sensor_id)
    nonce = secrets.token_hex(8)
    refusals = bus.subscribe(refusal_key(sensor_id, nonce), capacity=16)
    bus.declare_token(instance_key(sensor_id, nonce))
    bus.declare_token(sensor_presence_key(sensor_id))
    return Claim(sensor_id, refusals, grace_s)


class ClaimWatch:
    """The Actor's side: the first live instance of an id holds it, any other is refused
    (``taken``); when the holder's token goes, the oldest refused one still alive takes
    over (``ok``)."""

    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self.holder: dict[int, str] = {}
        self.refused: list[str] = []  # in refusal order

    def check(self, keys: set[str]) -> list[int]:
        """Given the live Sensor token ``keys``, answer every new instance of a held id;
        the ids of the instances refused now (one entry each)."""
        live: dict[int, set[str]] = {}
        for key in keys:
            parsed = parse_instance(key)
            if parsed is not None:
                live.setdefault(parsed[0], set()).add(parsed[1])
        out = []
        for sid, nonces in sorted(live.items()):
            if self.holder.get(sid) not in nonces:
                waiting = [n for n in self.refused if n in nonces]
                if waiting:  # its predecessor left: the first refused takes over
                    self.refused.remove(waiting[0])
                    self.bus.publish(refusal_key(sid, waiting[0]), OK)
                self.holder[sid] = waiting[0] if waiting else sorted(nonces)[0]
            for nonce in sorted(nonces - {self.holder[sid], *self.refused}):
                self.refused.append(nonce)
                self.bus.publish(refusal_key(sid, nonce), TAKEN)
                out.append(sid)
        return out

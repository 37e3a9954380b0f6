"""The Actor's plan message (downlink) and the bus keys.

Downlink, Actor -> Sensors, once per round: :class:`PlanMessage`, msgpack. Uplink, Sensor ->
Actor: the bit-exact payload of :mod:`common.codec`, raw bytes, nothing around it, so the
traffic measured is the paper's bits plus its 8-byte header. Keys are short because Zenoh
sends the whole key with every message.
"""

from __future__ import annotations

from dataclasses import dataclass

import msgpack

from common.errors import TdeError, is_int
from common.grid import Cell

PLAN_VERSION = 1
PLAN_KEY = "p"
SENSOR_KEY_PREFIX = "s"
PRESENCE_PREFIX = "l"
MAX_PLAN_BYTES = 1 << 20
#: The Actor's liveliness token, and the expression matching every Sensor's.
ACTOR_PRESENCE_KEY = f"{PRESENCE_PREFIX}/a"
SENSOR_PRESENCE_EXPR = f"{PRESENCE_PREFIX}/{SENSOR_KEY_PREFIX}/*"


def sensor_presence_key(sensor_id: int) -> str:
    """The liveliness token of Sensor ``sensor_id``: ``l/s/<id>``."""
    return f"{PRESENCE_PREFIX}/{SENSOR_KEY_PREFIX}/{sensor_id}"


def sensor_key(sensor_id: int, prefix: str = "") -> str:
    """Key a Sensor publishes its payloads under: ``s/<id>``."""
    return f"{prefix}{SENSOR_KEY_PREFIX}/{sensor_id}"


def sensor_id_from_key(key: str, prefix: str = "") -> int | None:
    """Inverse of :func:`sensor_key`; None when ``key`` is not a Sensor key."""
    head = f"{prefix}{SENSOR_KEY_PREFIX}/"
    if not key.startswith(head):
        return None
    return sensor_id_from_text(key[len(head):])


def sensor_id_from_text(text: str) -> int | None:
    """The Sensor id written as ``text`` the way :func:`sensor_key` writes it (ASCII digits,
    no leading zero, 1-255), else None: ``'²'`` or ``'٣'`` (``str.isdigit`` says yes,
    ``int`` then fails or reads another id) and ``'001'`` are not ids."""
    if not (text.isascii() and text.isdigit() and len(text) <= 3) or text[0] == "0":
        return None
    value = int(text)
    return value if value <= 255 else None


class MessageError(TdeError, ValueError):
    """A plan message could not be decoded; the text says why."""


@dataclass(frozen=True)
class PlanMessage:
    """Downlink of round ``t``: the path pi*_t and the Sensors' actions u^s_t.

    The Sensors turn pi*_t into the weights W_t (the paper's "Path Converter"). On the wire,
    msgpack ``[version, t, done, path, actions]`` with ``path`` a flat list
    ``[r0, c0, r1, c1, ...]`` and ``actions`` a flat list ``[sensor_id, action, ...]``
    (an absent Sensor chooses its own action or, with a predefined path, follows it).
    ``done`` tells the Sensors the mission is over.
    """

    t: int
    path: tuple[Cell, ...]
    actions: dict[int, int]
    done: bool = False

    def encode(self) -> bytes:
        flat_path = [v for cell in self.path for v in cell]
        flat_act = [v for item in sorted(self.actions.items()) for v in item]
        return msgpack.packb([PLAN_VERSION, self.t, self.done, flat_path, flat_act])

    @classmethod
    def decode(cls, data: bytes) -> PlanMessage:
        if len(data) > MAX_PLAN_BYTES:
            raise MessageError(f"plan message of {len(data)} bytes exceeds {MAX_PLAN_BYTES}")
        try:
            obj = msgpack.unpackb(data, strict_map_key=True, use_list=True)
        except Exception as e:  # msgpack raises several unrelated classes
            raise MessageError(f"plan message is not valid msgpack: {e}") from None
        if not isinstance(obj, list) or len(obj) != 5:
            raise MessageError("plan message must be a 5-element array")
        version, t, done, flat_path, flat_act = obj
        if version != PLAN_VERSION:
            raise MessageError(f"plan message version {version!r} (expected {PLAN_VERSION})")
        if not is_int(t) or t < 0:
            raise MessageError(f"plan round must be a non-negative integer, got {t!r}")
        if not isinstance(done, bool):
            raise MessageError("plan 'done' flag must be a boolean")
        for name, flat in (("path", flat_path), ("actions", flat_act)):
            if not isinstance(flat, list) or len(flat) % 2 or not all(map(is_int, flat)):
                raise MessageError(f"plan {name} must be a flat list of integer pairs")
        path = tuple((flat_path[i], flat_path[i + 1]) for i in range(0, len(flat_path), 2))
        actions = {flat_act[i]: flat_act[i + 1] for i in range(0, len(flat_act), 2)}
        return cls(t=t, path=path, actions=actions, done=done)



"""What the Actor tells a viewer about each round: the view messages on key ``v`` (msgpack).

One :class:`RoundView` per closed round, then one :class:`EndView` when the mission is over
(``docs/viewer.md``). Nobody in the mission reads them: only ``tde view`` subscribes (Zenoh
sends a put to matching subscribers only, so an unwatched mission pays the encoding alone).
Maps travel quantised to one byte a cell (:class:`MapView`): the Actor's decoded map x̂ and
its uncertainty h as ``round(255 v)``, the Actor's own observations as ``round(254 v)``
with 255 for a cell it has not seen. :func:`decode_view` of untrusted bytes raises
:class:`ViewMessageError` naming the field, never anything else. No transport here.

On the wire, a msgpack map: ``version``, ``kind`` (``"round"`` or ``"end"``) and the
fields below; cells are ``[row, col]``, paths flat ``[r0, c0, r1, c1, ...]``, per-Sensor
tables lists of rows starting with the Sensor id.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np

from common.errors import TdeError, is_int
from common.grid import Cell

VIEW_VERSION = 1
#: The key the Actor publishes its view messages on.
VIEW_KEY = "v"
MAX_VIEW_BYTES = 64 << 20
#: The byte of a cell the Actor has not seen (``MapView.seen``).
UNSEEN = 255
MAX_SIDE = 1 << 14


class ViewMessageError(TdeError, ValueError):
    """A view message could not be decoded; ``field`` names the part that is wrong."""

    def __init__(self, field: str, text: str) -> None:
        self.field = field
        super().__init__(f"view message: {field}: {text}")


@dataclass(frozen=True)
class MapView:
    """Three ``(H, W)`` maps as uint8 bytes, row-major: x̂, h (``round(255 v)``) and what
    the Actor saw (``round(254 v)``, :data:`UNSEEN` elsewhere)."""

    shape: tuple[int, int]
    xhat: bytes
    h: bytes
    seen: bytes

    @classmethod
    def from_arrays(cls, xhat: np.ndarray, h: np.ndarray, exact: np.ndarray) -> MapView:
        """Quantise x̂ and h (values in [0, 1], clipped) and the exact observations (NaN:
        not seen)."""
        shape = np.shape(xhat)
        if len(shape) != 2 or np.shape(h) != shape or np.size(exact) != np.size(xhat):
            raise ValueError(f"maps of shapes {np.shape(xhat)}, {np.shape(h)}, "
                             f"{np.shape(exact)}: expected three of one (H, W)")
        seen = np.full(np.size(exact), UNSEEN, dtype=np.uint8)
        flat = np.asarray(exact, dtype=float).ravel()
        known = ~np.isnan(flat)
        seen[known] = quantise(flat[known], 254)
        return cls(shape=(int(shape[0]), int(shape[1])), xhat=quantise(xhat, 255).tobytes(),
                   h=quantise(h, 255).tobytes(), seen=seen.tobytes())

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """x̂, h and the observations as float ``(H, W)`` arrays (NaN: not seen)."""
        def grid(data: bytes, scale: int) -> np.ndarray:
            return np.frombuffer(data, dtype=np.uint8).reshape(self.shape) / scale

        seen = grid(self.seen, 254)
        seen[np.frombuffer(self.seen, dtype=np.uint8).reshape(self.shape) == UNSEEN] = np.nan
        return grid(self.xhat, 255), grid(self.h, 255), seen


def quantise(values: np.ndarray, top: int) -> np.ndarray:
    """``round(top v)`` of ``v`` clipped to [0, 1], as uint8 (NaN counts as 0)."""
    v = np.nan_to_num(np.asarray(values, dtype=float).ravel(), nan=0.0)
    return np.rint(np.clip(v, 0.0, 1.0) * top).astype(np.uint8)


@dataclass(frozen=True)
class LinkView:
    """One Sensor's link budget from the mission (None: unlimited)."""

    bits_per_round: int | None = None
    rate_bps: float | None = None


@dataclass(frozen=True)
class ViewEvent:
    """Something that happened in the round: ``started``, ``missing`` (at the start),
    ``joined``, ``left``, ``duplicate_sensor``, ``dropped``, ``late`` (of one Sensor), or
    a verdict (``stale``, ``duplicate``, ``malformed``, ``forged``, ``unknown_sender``,
    ...) ``count`` times (``sensor`` None)."""

    event: str
    sensor: int | None = None
    count: int = 1


@dataclass(frozen=True)
class RoundView:
    """Round ``t`` once closed and the Actor has moved. Times in seconds; bits of payloads
    (header included) that reached the Actor in the round, and those it accepted (on the
    wire one row per Sensor for both, so a Sensor in one table is 0 in the other)."""

    t: int
    horizon: int  # T: the last round Sensors take part in
    max_steps: int
    shape: tuple[int, int]
    start: Cell
    goal: Cell
    actor: Cell
    plan: tuple[Cell, ...]
    route: tuple[Cell, ...]
    sensors: dict[int, Cell]
    trails: dict[int, tuple[Cell, ...]]
    active: tuple[int, ...]
    accepted: tuple[int, ...]
    bits_received: dict[int, int]
    bits_accepted: dict[int, int]
    links: dict[int, LinkView]
    events: tuple[ViewEvent, ...]
    verdicts: dict[str, int]
    plan_s: float
    wait_s: float
    close_s: float
    deadline_hit: bool
    maps: MapView | None = None


@dataclass(frozen=True)
class EndView:
    """The mission is over: its cost C, steps and ``bits_total`` (the summary's)."""

    steps: int
    cost: float
    bits_total: int
    reached_goal: bool
    interrupted: bool
    maps: MapView | None = None


def _flat(cells: Any) -> list[int]:
    return [int(v) for cell in cells for v in cell]


def _maps(m: MapView | None) -> dict[str, Any] | None:
    if m is None:
        return None
    return {"shape": list(m.shape), "xhat": m.xhat, "h": m.h, "seen": m.seen}


def encode_view(msg: RoundView | EndView) -> bytes:
    """The msgpack bytes of ``msg`` (:func:`decode_view` is the inverse)."""
    if isinstance(msg, EndView):
        body: dict[str, Any] = {
            "kind": "end", "steps": msg.steps, "cost": float(msg.cost),
            "bits_total": msg.bits_total, "reached_goal": msg.reached_goal,
            "interrupted": msg.interrupted, "maps": _maps(msg.maps)}
    else:
        body = {
            "kind": "round", "t": msg.t, "horizon": msg.horizon, "max_steps": msg.max_steps,
            "shape": list(msg.shape), "start": list(msg.start), "goal": list(msg.goal),
            "actor": list(msg.actor), "plan": _flat(msg.plan), "route": _flat(msg.route),
            "sensors": [[s, *c] for s, c in sorted(msg.sensors.items())],
            "trails": [[s, _flat(tr)] for s, tr in sorted(msg.trails.items())],
            "active": list(msg.active), "accepted": list(msg.accepted),
            "bits": [[s, msg.bits_received.get(s, 0), msg.bits_accepted.get(s, 0)]
                     for s in sorted(set(msg.bits_received) | set(msg.bits_accepted))],
            "links": [[s, b.bits_per_round, b.rate_bps] for s, b in sorted(msg.links.items())],
            "events": [[e.event, e.sensor, e.count] for e in msg.events],
            "verdicts": dict(msg.verdicts), "plan_s": float(msg.plan_s),
            "wait_s": float(msg.wait_s), "close_s": float(msg.close_s),
            "deadline_hit": msg.deadline_hit, "maps": _maps(msg.maps)}
    return msgpack.packb({"version": VIEW_VERSION, **body}, use_bin_type=True)


def decode_view(data: bytes) -> RoundView | EndView:
    """Parse one view message; any defect raises :class:`ViewMessageError` naming the field."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise ViewMessageError("message", f"expected bytes, got {type(data).__name__}")
    if len(data) > MAX_VIEW_BYTES:
        raise ViewMessageError("message", f"{len(data)} bytes exceed {MAX_VIEW_BYTES}")
    try:
        obj = msgpack.unpackb(bytes(data), raw=False, strict_map_key=True, use_list=True)
    except Exception as e:  # msgpack raises several unrelated classes
        raise ViewMessageError("message", f"not valid msgpack: {e}") from None
    if not isinstance(obj, dict):
        raise ViewMessageError("message", "must be a msgpack map")
    f = _Fields(obj)
    if f.get("version") != VIEW_VERSION:
        raise ViewMessageError("version", f"{obj.get('version')!r} (expected {VIEW_VERSION})")
    kind = f.get("kind")
    if kind == "end":
        return _decode_end(f)
    if kind == "round":
        return _decode_round(f)
    raise ViewMessageError("kind", f"{kind!r} is neither 'round' nor 'end'")


def _decode_end(f: _Fields) -> EndView:
    return EndView(steps=f.integer("steps"), cost=f.number("cost"),
                   bits_total=f.integer("bits_total"), reached_goal=f.boolean("reached_goal"),
                   interrupted=f.boolean("interrupted"), maps=f.maps("maps"))


def _decode_round(f: _Fields) -> RoundView:
    shape = f.shape("shape")
    ids = f.sensor_rows
    bits = ids("bits", 3, lambda row: (f.integer("bits", row[1]), f.integer("bits", row[2])))
    return RoundView(
        t=f.integer("t"), horizon=f.integer("horizon"), max_steps=f.integer("max_steps"),
        shape=shape, start=f.cell("start", shape), goal=f.cell("goal", shape),
        actor=f.cell("actor", shape), plan=f.path("plan", shape), route=f.path("route", shape),
        sensors=ids("sensors", 3, lambda row: f.cell("sensors", shape, row[1:])),
        trails=ids("trails", 2, lambda row: f.path("trails", shape, row[1])),
        active=f.ids("active"), accepted=f.ids("accepted"),
        bits_received={s: b[0] for s, b in bits.items()},
        bits_accepted={s: b[1] for s, b in bits.items()},
        links=ids("links", 3, lambda row: LinkView(
            f.integer("links", row[1], optional=True), f.number("links", row[2], optional=True))),
        events=f.events("events"), verdicts=f.verdicts("verdicts"),
        plan_s=f.number("plan_s"), wait_s=f.number("wait_s"), close_s=f.number("close_s"),
        deadline_hit=f.boolean("deadline_hit"), maps=f.maps("maps"))


_MISSING = object()


class _Fields:
    """Typed reads of one decoded map; every failure names its field."""

    def __init__(self, obj: dict[str, Any]) -> None:
        self.obj = obj

    def get(self, name: str, value: Any = _MISSING) -> Any:
        if value is not _MISSING:
            return value
        if name not in self.obj:
            raise ViewMessageError(name, "missing")
        return self.obj[name]

    def integer(self, name: str, value: Any = _MISSING, *, optional: bool = False,
                low: int = 0, high: int = 1 << 62) -> Any:
        v = self.get(name, value)
        if optional and v is None:
            return None
        if not is_int(v) or not low <= v <= high:
            raise ViewMessageError(name, f"expected an integer in [{low}, {high}], got {v!r}")
        return v

    def number(self, name: str, value: Any = _MISSING, *, optional: bool = False) -> Any:
        v = self.get(name, value)
        if optional and v is None:
            return None
        if not (is_int(v) or isinstance(v, float)) or not math.isfinite(v) or v < 0:
            raise ViewMessageError(name, f"expected a finite number >= 0, got {v!r}")
        return float(v)

    def boolean(self, name: str) -> bool:
        v = self.get(name)
        if not isinstance(v, bool):
            raise ViewMessageError(name, f"expected a boolean, got {v!r}")
        return v

    def listed(self, name: str, value: Any = _MISSING) -> list[Any]:
        v = self.get(name, value)
        if not isinstance(v, list):
            raise ViewMessageError(name, f"expected a list, got {type(v).__name__}")
        return v

    def shape(self, name: str, value: Any = _MISSING) -> tuple[int, int]:
        v = self.listed(name, value)
        if len(v) != 2:
            raise ViewMessageError(name, "expected [height, width]")
        return (self.integer(name, v[0], low=1, high=MAX_SIDE),
                self.integer(name, v[1], low=1, high=MAX_SIDE))

    def cell(self, name: str, shape: tuple[int, int], value: Any = _MISSING) -> Cell:
        v = self.listed(name, value)
        if len(v) != 2:
            raise ViewMessageError(name, "expected a cell [row, col]")
        return (self.integer(name, v[0], high=shape[0] - 1),
                self.integer(name, v[1], high=shape[1] - 1))

    def path(self, name: str, shape: tuple[int, int], value: Any = _MISSING
             ) -> tuple[Cell, ...]:
        flat = self.listed(name, value)
        if len(flat) % 2:
            raise ViewMessageError(name, "expected a flat list of [row, col] pairs")
        return tuple(self.cell(name, shape, flat[i:i + 2]) for i in range(0, len(flat), 2))

    def ids(self, name: str) -> tuple[int, ...]:
        return tuple(self.integer(name, s, low=1, high=255) for s in self.listed(name))

    def sensor_rows(self, name: str, width: int, read: Any) -> dict[int, Any]:
        out: dict[int, Any] = {}
        for row in self.listed(name):
            if not isinstance(row, list) or len(row) != width:
                raise ViewMessageError(name, f"expected rows of {width} values, got {row!r}")
            out[self.integer(name, row[0], low=1, high=255)] = read(row)
        return out

    def events(self, name: str) -> tuple[ViewEvent, ...]:
        out = []
        for row in self.listed(name):
            if not isinstance(row, list) or len(row) != 3:
                raise ViewMessageError(name, f"expected [event, sensor, count], got {row!r}")
            event = row[0]
            if not isinstance(event, str) or not 0 < len(event) <= 40 or not event.isprintable():
                raise ViewMessageError(name, f"event name {event!r}")
            out.append(ViewEvent(event, self.integer(name, row[1], optional=True, low=1,
                                                     high=255), self.integer(name, row[2])))
        return tuple(out)

    def verdicts(self, name: str) -> dict[str, int]:
        v = self.get(name)
        if not isinstance(v, dict) or not all(isinstance(k, str) for k in v):
            raise ViewMessageError(name, "expected a map of names to counts")
        return {k: self.integer(name, n) for k, n in v.items()}

    def maps(self, name: str) -> MapView | None:
        v = self.get(name)
        if v is None:
            return None
        if not isinstance(v, dict):
            raise ViewMessageError(name, "expected a map or nil")
        sub = _Fields(v)
        shape = sub.shape(f"{name}.shape", sub.get("shape"))
        planes = {}
        for plane in ("xhat", "h", "seen"):
            data = v.get(plane)
            if not isinstance(data, bytes) or len(data) != shape[0] * shape[1]:
                raise ViewMessageError(f"{name}.{plane}",
                                       f"expected {shape[0] * shape[1]} bytes")
            planes[plane] = data
        return MapView(shape=shape, **planes)

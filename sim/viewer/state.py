"""What the viewer knows of a mission, from the messages it has seen: :class:`ViewerState`.

Fed with every message the viewer receives (the Actor's views on ``v``, its plans on
``p``, the Sensors' payloads on ``s/<id>`` when this peer can see them) and with the
presence tokens alive (``l/**``); read as JSON by the web page (:meth:`snapshot`, and the
maps apart, :meth:`maps`, since they are large and change at most twice a second). A
message that does not decode is counted by key and in the events, never raised. Thread-
safe: the viewer's loop writes, the HTTP threads read and wait for changes.

The Actor's own view (``bits`` per Sensor and round: what reached the Actor and what it
accepted) is the reference; the payload bits the viewer counts itself (``seen``, 8 x the
bytes of each payload under the round of its header) exist only where the viewer shares a
link or a router with the Sensors: peers do not forward other peers' traffic.
"""

from __future__ import annotations

import base64
import struct
import threading
import time
from collections import deque
from typing import Any

import numpy as np

from common.messages import (
    ACTOR_PRESENCE_KEY,
    PLAN_KEY,
    MessageError,
    PlanMessage,
    sensor_id_from_key,
    sensor_id_from_text,
)
from common.view_messages import (
    VIEW_KEY,
    EndView,
    MapView,
    RoundView,
    ViewMessageError,
    decode_view,
    quantise,
)

#: The first 8 bytes of a Sensor payload (common/codec.py): version, id, round, row, col.
PAYLOAD_HEADER = struct.Struct(">BBHHH")
#: How many events, rounds of timing and rounds of link bits the page gets.
MAX_EVENTS = 200
MAX_ROUNDS = 400


def _cells(cells: Any) -> list[list[int]]:
    return [list(map(int, c)) for c in cells]


def _b64(data: bytes | None) -> str | None:
    return base64.b64encode(data).decode("ascii") if data is not None else None


class ViewerState:
    """The mission as seen so far; ``truth`` (optional): the true map, ``(H, W)`` in [0, 1]."""

    def __init__(self, truth: np.ndarray | None = None, *, now: Any = time.monotonic) -> None:
        self.now = now
        self.truth = None if truth is None else np.asarray(truth, dtype=float)
        self._cv = threading.Condition()
        self.version = 0
        self.messages = 0
        self.malformed = {"v": 0, "p": 0, "s": 0}
        self.events: deque[dict[str, Any]] = deque(maxlen=MAX_EVENTS)
        self.actor_present = False
        self.alive: set[str] = set()
        self._reset()

    def _reset(self) -> None:
        self.view: RoundView | None = None
        self.end: EndView | None = None
        self.plan_t: int | None = None
        self.plan: list[list[int]] = []
        self.timing: dict[int, list[Any]] = {}
        self.bits: dict[int, dict[int, list[int]]] = {}  # sensor -> round -> [recv, acc]
        self.seen_bits: dict[int, dict[int, int]] = {}  # sensor -> round -> bits
        self.map_view: MapView | None = None
        self.maps_t: int | None = None
        self.maps_version = 0

    # -- input -------------------------------------------------------------------
    def on_message(self, key: str, payload: bytes) -> None:
        """One message received on ``key``."""
        with self._cv:
            self.messages += 1
            if key == VIEW_KEY:
                self._on_view(payload)
            elif key == PLAN_KEY:
                self._on_plan(payload)
            elif sensor_id_from_key(key) is not None:
                self._on_payload(key, payload)
            self._changed()

    def on_presence(self, alive: set[str]) -> None:
        """The presence tokens alive now (``l/a``, ``l/s/<id>``, ...): joins and leaves."""
        with self._cv:
            alive = {k for k in alive if k.count("/") <= 2}  # not the instance tokens
            if alive == self.alive:
                return
            for key in sorted(alive - self.alive):
                self._event("token_appeared", key=key)
            for key in sorted(self.alive - alive):
                self._event("token_gone", key=key)
            self.alive = alive
            self.actor_present = ACTOR_PRESENCE_KEY in alive
            self._changed()

    def _on_view(self, payload: bytes) -> None:
        try:
            msg = decode_view(payload)
        except ViewMessageError as e:
            self._malformed("v", str(e))
            return
        if isinstance(msg, EndView):
            self.end = msg
            self._event("mission_ended", count=msg.steps, source="actor")
            if msg.maps is not None:
                self._set_maps(msg.maps, msg.steps)
            return
        if self.end is not None:  # a new mission: forget the old one
            self._reset()
            self._event("new_mission")
        elif self.view is not None and msg.t <= self.view.t:
            self._event("actor_restarted", count=msg.t)
        self.view = msg
        for e in msg.events:
            self._event(e.event, sensor=e.sensor, count=e.count, source="actor")
        self.timing[msg.t] = [msg.t, 1e3 * msg.plan_s, 1e3 * msg.wait_s, 1e3 * msg.close_s,
                              msg.deadline_hit]
        for sid in set(msg.links) | set(msg.bits_received) | set(msg.bits_accepted):
            per = self.bits.setdefault(sid, {})
            got = [msg.bits_received.get(sid, 0), msg.bits_accepted.get(sid, 0)]
            if sid in msg.active or any(got):  # the rounds of the link, not the walk after
                per[msg.t] = got
        if msg.maps is not None:
            self._set_maps(msg.maps, msg.t)
        self._trim()

    def _on_plan(self, payload: bytes) -> None:
        try:
            plan = PlanMessage.decode(payload)
        except MessageError as e:
            self._malformed("p", str(e))
            return
        if not plan.done:
            self.plan_t, self.plan = plan.t, _cells(plan.path)

    def _on_payload(self, key: str, payload: bytes) -> None:
        sid = sensor_id_from_key(key)
        if len(payload) < PAYLOAD_HEADER.size:
            self._malformed("s", f"{key}: {len(payload)} bytes, shorter than the header")
            return
        _version, header_id, t, _row, _col = PAYLOAD_HEADER.unpack_from(payload)
        if header_id != sid:
            self._malformed("s", f"{key}: the header says Sensor {header_id}")
            return
        per = self.seen_bits.setdefault(sid, {})
        per[t] = per.get(t, 0) + 8 * len(payload)

    def _set_maps(self, maps: MapView, t: int) -> None:
        self.map_view, self.maps_t = maps, t
        self.maps_version += 1

    def _malformed(self, what: str, text: str) -> None:
        self.malformed[what] += 1
        self._event("malformed_" + what, text=text[:200])

    def _event(self, event: str, *, sensor: int | None = None, count: int = 1,
               source: str = "viewer", key: str | None = None, text: str | None = None
               ) -> None:
        t = self.view.t if self.view is not None else None
        if key is not None and sensor is None:
            sensor = sensor_id_from_text(key.rsplit("/", 1)[-1]) if "/s/" in key else None
        self.events.appendleft({"t": t, "event": event, "sensor": sensor, "count": count,
                                "source": source, "key": key, "text": text,
                                "at": round(self.now(), 3)})

    def _trim(self) -> None:
        for table in (self.timing, *self.bits.values(), *self.seen_bits.values()):
            while len(table) > MAX_ROUNDS:
                del table[min(table)]

    def _changed(self) -> None:
        self.version += 1
        self._cv.notify_all()

    # -- output ------------------------------------------------------------------
    def wait_change(self, version: int, timeout: float) -> int:
        """Wait up to ``timeout`` s for a version other than ``version``; the current one."""
        with self._cv:
            self._cv.wait_for(lambda: self.version != version, timeout=timeout)
            return self.version

    def snapshot(self) -> dict[str, Any]:
        """Everything the page draws but the maps, as JSON-ready values."""
        with self._cv:
            v = self.view
            return {
                "version": self.version, "status": self._status(),
                "shape": list(v.shape) if v else None, "start": list(v.start) if v else None,
                "goal": list(v.goal) if v else None, "actor": list(v.actor) if v else None,
                "route": _cells(v.route) if v else [], "plan": self._plan(),
                "sensors": self._sensors(), "links": self._links(),
                "events": list(self.events), "timing": [self.timing[t] for t in
                                                        sorted(self.timing)],
                "verdicts": dict(v.verdicts) if v else {},
                "maps_version": self.maps_version, "maps_t": self.maps_t,
            }

    def _status(self) -> dict[str, Any]:
        v, end = self.view, self.end
        phase = "ended" if end else "running" if v else "waiting"
        return {
            "phase": phase, "actor_present": self.actor_present,
            "t": v.t if v else None, "horizon": v.horizon if v else None,
            "max_steps": v.max_steps if v else None, "messages": self.messages,
            "malformed": dict(self.malformed), "truth": self._truth_source(),
            "end": None if end is None else {
                "steps": end.steps, "cost": end.cost, "bits_total": end.bits_total,
                "reached_goal": end.reached_goal, "interrupted": end.interrupted},
        }

    def _plan(self) -> list[list[int]]:
        v = self.view
        if self.plan_t is not None and (v is None or self.plan_t > v.t):
            return self.plan  # a newer plan than the last closed round's
        return _cells(v.plan) if v else []

    def _sensors(self) -> list[dict[str, Any]]:
        v = self.view
        if v is None:
            return []
        out = []
        for sid in sorted(set(v.sensors) | set(v.trails)):
            present = f"l/s/{sid}" in self.alive if any("/s/" in k for k in self.alive) \
                else None
            out.append({"id": sid, "position": list(v.sensors.get(sid, ())) or None,
                        "trail": _cells(v.trails.get(sid, ())), "active": sid in v.active,
                        "accepted": sid in v.accepted, "present": present})
        return out

    def _links(self) -> list[dict[str, Any]]:
        v = self.view
        ids = sorted(set(self.bits) | set(self.seen_bits) | (set(v.links) if v else set()))
        out = []
        for sid in ids:
            budget = v.links.get(sid) if v else None
            rounds, seen = self.bits.get(sid, {}), self.seen_bits.get(sid, {})
            out.append({
                "id": sid, "bits_per_round": budget.bits_per_round if budget else None,
                "rate_bps": budget.rate_bps if budget else None,
                "rounds": [[t, *rounds[t], seen.get(t)] for t in sorted(rounds)],
                "seen": [[t, seen[t]] for t in sorted(seen)],
            })
        return out

    def _truth_source(self) -> str:
        v = self.view
        if self.truth is not None and (v is None or tuple(self.truth.shape) == v.shape):
            return "mission"
        return "actor"

    def maps(self) -> dict[str, Any]:
        """The last maps, base64 uint8 row-major: ``truth`` (the mission's map, or what the
        Actor saw; 255 = not seen), ``xhat`` and ``h`` (``round(255 v)``)."""
        with self._cv:
            m = self.map_view
            truth = None
            if self._truth_source() == "mission":
                truth = quantise(self.truth, 254).tobytes()
            elif m is not None:
                truth = m.seen
            shape = list(m.shape) if m else (list(self.truth.shape) if truth else None)
            final = self.end is not None and self.end.maps is not None
            return {"version": self.maps_version, "t": self.maps_t, "final": final,
                    "shape": shape,
                    "truth_source": self._truth_source(), "truth": _b64(truth),
                    "xhat": _b64(m.xhat if m else None), "h": _b64(m.h if m else None)}

"""The Actor's view of each round for ``tde view``: :mod:`common.view_messages` on key ``v``.

:class:`ViewPublisher` is fed by three hook lines of :class:`actor.runtime.ActorRuntime`:
:meth:`~ViewPublisher.planned` as a round's exchange begins, :meth:`~ViewPublisher.closed`
once the round is closed and the Actor has moved, :meth:`~ViewPublisher.ended` with the
result. It only reads what the runtime keeps (the membership events, the verdict counts,
the uplink counters, the round's timing) and never changes it: the view key is in no
counter, and the maps are taken when they cost nothing. The decoded map of the plan of
round ``t`` is cached in the decoder until the round closes, so :meth:`planned` reads it
for free; a map taken after the round would be the next plan's decode, done early (and
missing from that plan's ``plan_s``). Maps go out at round 0, at the last round, and
otherwise at most every ``maps_every_s`` of wall time. A failure to publish is logged
once and counted in ``errors``; it never reaches the mission.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

from common.view_messages import (
    VIEW_KEY,
    EndView,
    LinkView,
    MapView,
    RoundView,
    ViewEvent,
    encode_view,
)

log = logging.getLogger("tde.actor")

#: Wall seconds between two map snapshots (round 0 and the last round always have one).
MAPS_EVERY_S = 0.5
#: Verdict counters whose growth in a round is an event of the round.
COUNTED = ("stale", "duplicate", "malformed", "forged", "unknown_sender", "receive_errors")


class NoView:
    """What ``--no-view`` gives the runtime: the hooks, doing nothing."""

    errors = 0
    published = 0

    def planned(self, t: int, path: Any) -> None:
        """Nothing (see :meth:`ViewPublisher.planned`)."""

    def closed(self, t: int, active: list[int]) -> None:
        """Nothing (see :meth:`ViewPublisher.closed`)."""

    def ended(self, result: Any, interrupted: bool) -> None:
        """Nothing (see :meth:`ViewPublisher.ended`)."""


class ViewPublisher(NoView):
    """Publishes one :class:`RoundView` per round of ``rt`` (an ``ActorRuntime``: its
    ``bus``, ``mission``, ``params``, ``node``, ``logic``, ``up``, ``membership``,
    ``round_timing``) and one :class:`EndView` at the end."""

    def __init__(self, rt: Any, *, maps_every_s: float | None = None,
                 wall: Callable[[], float] | None = None) -> None:
        self.rt = rt
        self.maps_every_s = MAPS_EVERY_S if maps_every_s is None else maps_every_s
        self.wall = wall or time.monotonic
        self.errors = 0
        self.published = 0
        self.links = {s: LinkView(cfg.bits_per_round, cfg.rate_bps)
                      for s in rt.ids for cfg in [rt.mission.link_of(s)]}
        self.maps: MapView | None = None  # taken by planned(), sent by closed()
        self.maps_at: float | None = None
        self.membership_seen = 0
        self.counts: dict[str, int] = {}
        self.bits_before: dict[int, int] = {}

    @classmethod
    def for_runtime(cls, rt: Any, enabled: bool) -> NoView:
        return cls(rt) if enabled else NoView()

    # -- hooks -----------------------------------------------------------------------
    def planned(self, t: int, path: Any) -> None:
        """Round ``t`` is planned (``path``: pi*_t): take the maps if they are due."""
        logic, p = self.rt.logic, self.rt.params
        last = t + 1 >= p.max_actor_steps or (len(path) > 1 and tuple(path[1]) == p.goal)
        now = self.wall()
        if t == 0 or last or self.maps_at is None or now - self.maps_at >= self.maps_every_s:
            self.maps = self._guarded(lambda: MapView.from_arrays(
                logic.estimate(), logic.uncertainty(), logic.decoder.exact.reshape(
                    logic.map_shape)))
            self.maps_at = now

    def closed(self, t: int, active: list[int]) -> None:
        """Round ``t`` is closed and the Actor has moved: publish its view."""
        msg = self._guarded(lambda: self.round_view(t, active))
        self.maps = None
        if msg is not None:
            self._publish(msg)

    def ended(self, result: Any, interrupted: bool) -> None:
        """The mission is over (``result``: the :class:`~actor.result.EpisodeResult`)."""
        logic = self.rt.logic

        def end() -> EndView:
            maps = MapView.from_arrays(logic.estimate(), logic.uncertainty(),
                                       logic.decoder.exact.reshape(logic.map_shape))
            s = result.summary()
            return EndView(steps=int(s["steps"]), cost=float(s["cost"]),
                           bits_total=int(s["bits_total"]),
                           reached_goal=bool(s["reached_goal"]), interrupted=interrupted,
                           maps=maps)

        msg = self._guarded(end)
        if msg is not None:
            self._publish(msg)

    # -- the round's view --------------------------------------------------------------
    def round_view(self, t: int, active: list[int]) -> RoundView:
        rt = self.rt
        logic, node, p = rt.logic, rt.node, rt.params
        timing = rt.round_timing if active and rt.round_timing is not None else None
        accepted = tuple(sorted(timing.arrivals)) if timing is not None else ()
        received = {s: int(rt.up.received_bits[s]) for s in rt.ids}
        bits = {s: n - self.bits_before.get(s, 0) for s, n in received.items()}
        self.bits_before = received
        return RoundView(
            t=t, horizon=p.T, max_steps=p.max_actor_steps, shape=tuple(logic.map_shape),
            start=tuple(p.start), goal=tuple(p.goal), actor=tuple(logic.position),
            plan=tuple(logic.path), route=tuple(logic.trajectory),
            sensors={s: tuple(c) for s, c in logic.sensor_positions.items()},
            trails={s: tuple(tr) for s, tr in node.trajectories.items()},
            active=tuple(active), accepted=accepted, bits_received=bits,
            bits_accepted=dict(rt.up.round_bits.get(t, {})), links=self.links,
            events=tuple(self._events(timing)), verdicts=self._verdicts(),
            plan_s=node.plan_s, wait_s=timing.wait_s if timing else 0.0,
            close_s=node.close_s if active else 0.0,
            deadline_hit=bool(timing.deadline_hit) if timing else False, maps=self.maps)

    def _verdicts(self) -> dict[str, int]:
        rt = self.rt
        out = {v.value: int(n) for v, n in rt.logic.stats.verdicts.items()}
        out["unknown_sender"] = rt.up.unknown_sender
        out["receive_errors"] = rt.up.receive_errors
        return out

    def _events(self, timing: Any) -> list[ViewEvent]:
        """The round's membership events (as the runtime recorded them; in the first view
        also each Sensor ``started`` or ``missing`` at the start), the Sensors dropped or
        late in it, and the verdicts that grew."""
        rt = self.rt
        out = []
        if not self.published:  # the first view: who was there when the rounds began
            out += [ViewEvent("missing" if s in rt.missing_at_start else "started", s)
                    for s in rt.ids]
        new = rt.membership[self.membership_seen:]
        self.membership_seen = len(rt.membership)
        out += [ViewEvent(str(e["event"]), int(e["sensor"])) for e in new]
        if timing is not None:
            out += [ViewEvent("dropped", s) for s in sorted(timing.dropped)]
            if timing.deadline_hit:
                out += [ViewEvent("late", s) for s in timing.active
                        if s not in timing.arrivals and s not in timing.dropped]
        counts = self._verdicts()
        for name in COUNTED:
            grew = counts.get(name, 0) - self.counts.get(name, 0)
            if grew > 0:
                out.append(ViewEvent(name, None, grew))
        self.counts = counts
        return out

    # -- publishing --------------------------------------------------------------------
    def _guarded(self, make: Callable[[], Any]) -> Any:
        try:
            return make()
        except Exception as e:  # the view must never stop the mission
            self._failed(f"could not build the view: {e}")
            return None

    def _publish(self, msg: RoundView | EndView) -> None:
        try:
            self.rt.bus.publish(VIEW_KEY, encode_view(msg))
            self.published += 1
        except Exception as e:
            self._failed(f"could not publish on {VIEW_KEY!r}: {e}")

    def _failed(self, text: str) -> None:
        self.errors += 1
        if self.errors == 1:
            log.warning("actor: view: %s (further failures are not logged)", text)

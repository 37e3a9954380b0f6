"""The Actor process: the rounds of :func:`actor.rounds.run_rounds` over a bus.

:func:`run_actor` is transport-free (Zenoh in ``tde actor``, the in-memory hub in tests):
:class:`ActorRuntime` is the round :class:`~actor.rounds.Exchange` with membership
(presence tokens) and a per-round deadline, the protocol of ``docs/runtime.md``,
"Protocol", timed on an injected :class:`~common.transport.clock.Clock` (virtual time in
tests). The summary's additions are built in :mod:`actor.runtime_report`, which also holds
:class:`RoundTiming` and :class:`ActorRun` (importable from here as before).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Sequence
from typing import Any

from actor.baseline import uninformed_cost
from actor.node import Verdict
from actor.payload_log import LoggedRound, PayloadLog
from actor.replay import replay_rounds, resume_open_round
from actor.rounds import ActorNode, Exchange, Framing, run_rounds
from actor.runtime_report import ActorRun, RoundTiming, UplinkCounts, runtime_extras
from actor.view_publisher import ViewPublisher
from common.messages import (
    ACTOR_PRESENCE_KEY,
    SENSOR_KEY_PREFIX,
    SENSOR_PRESENCE_EXPR,
    PlanMessage,
    sensor_id_from_key,
    sensor_id_from_text,
    sensor_presence_key,
)
from common.methods import method
from common.mission import Mission
from common.transport.bus import Bus, Message, key_matches
from common.transport.clock import Clock, SystemClock
from common.transport.id_claims import SENSOR_TOKENS_EXPR, ClaimWatch

log = logging.getLogger("tde.actor")

__all__ = ["ActorRun", "ActorRuntime", "Framing", "RoundTiming", "run_actor"]


class ActorRuntime(Exchange):
    """One mission as the Actor (use :func:`run_actor`): the rounds' exchange over ``bus``."""

    def __init__(self, mission: Mission, bus: Bus, *, stop: threading.Event | None = None,
                 progress: Callable[[dict[str, Any]], None] | None = None,
                 framing: Framing | None = None, poll_s: float = 0.02,
                 payload_log: PayloadLog | None = None,
                 recovered: list[LoggedRound] | None = None,
                 clock: Clock | None = None, endpoints: Sequence[str] = (),
                 view: bool = True) -> None:
        self.mission = mission
        self.endpoints = list(endpoints)  # where the Sensors reach this Actor (for the log)
        self.bus = bus
        self.stop = stop or threading.Event()
        self.progress = progress
        self.framing = framing
        self.poll_s = poll_s
        self.clock = clock or SystemClock()
        self.method = method(mission.method, direction=mission.direction)
        self.params = mission.run_params()
        self.grid = mission.grid
        self.ids = mission.sensor_ids
        self.starts = mission.sensor_starts()
        self.node = ActorNode.build(self.grid, self.params, self.method, self.starts, bus,
                                    framing=framing)
        self.logic = self.node.logic
        self.uplink = bus.subscribe(f"{SENSOR_KEY_PREFIX}/*", capacity=mission.inbox_capacity)
        self.up = UplinkCounts()
        self.timing: list[RoundTiming] = []
        self.membership: list[dict[str, Any]] = []
        self.claims = ClaimWatch(bus)
        self.missing_at_start: list[int] = []
        self.payload_log = payload_log
        self.recovered = recovered or []
        self.recovery: dict[str, Any] | None = None
        self.replaying = False
        # the round in progress: membership seen before it, the open round of a log
        self.alive_before: set[int] = set()
        self.open_round: LoggedRound | None = None
        self.round_timing: RoundTiming | None = None
        self.comm_start: float | None = None
        self.comm_end: float | None = None
        self.view = ViewPublisher.for_runtime(self, view)  # key v, for tde view (--no-view)

    # -- membership ---------------------------------------------------------
    def alive_ids(self) -> set[int]:
        """The configured Sensors whose token is alive; a second instance of a held id is
        refused here (common/transport/id_claims.py) and kept as ``duplicate_sensor``."""
        keys = self.bus.alive(SENSOR_TOKENS_EXPR)  # one look: presence and instance tokens
        for sid in self.claims.check(keys):
            self.membership.append({"t": self.logic.round, "sensor": sid,
                                    "event": "duplicate_sensor", "at": self.clock.now()})
            log.warning("actor: a second Sensor %d appeared and was refused", sid)
        out = set()
        for key in keys:
            if not key_matches(SENSOR_PRESENCE_EXPR, key):
                continue
            sid = sensor_id_from_text(key.rsplit("/", 1)[-1])
            if sid is not None and sid in self.starts:
                out.add(sid)
        return out

    def wait_join(self) -> None:
        """Wait (bounded) for every configured Sensor's token; go on without the missing ones."""
        clock = self.clock
        deadline = clock.now() + self.mission.join_timeout_s
        want, seen = set(self.ids), set()
        while not self.stop.is_set() and clock.now() < deadline:
            alive = self.alive_ids()
            for sid in sorted(alive - seen):
                seen.add(sid)
                log.info("actor: Sensor %d joined (%d of %d)", sid, len(seen), len(want))
            if want <= alive:
                break
            clock.sleep(0.01)
        self.missing_at_start = sorted(want - self.alive_ids())
        if self.missing_at_start and not self.stop.is_set():
            log.warning("actor: starting without Sensors %s (no presence token %s after "
                        "%.1f s%s)", self.missing_at_start,
                        ", ".join(map(sensor_presence_key, self.missing_at_start)),
                        self.mission.join_timeout_s, reached_at(self.endpoints))

    def _track(self, t: int, before: set[int], now: set[int]) -> None:
        for sid in sorted(now - before):
            self.membership.append({"t": t, "sensor": sid, "event": "joined",
                                    "at": self.clock.now()})
            log.info("actor: Sensor %d joined, taken in at round %d", sid, t)
        for sid in sorted(before - now):
            self._left(t, sid, self.clock.now(), "before")

    def _left(self, t: int, sid: int, at: float, when: str) -> None:
        self.membership.append({"t": t, "sensor": sid, "event": "left", "at": at})
        log.warning("actor: Sensor %d left %s round %d", sid, when, t)

    # -- uplink ---------------------------------------------------------------
    def take(self, msg: Message) -> tuple[int | None, Verdict | None]:
        """Judge one uplink message; nothing in it can raise out of here."""
        up = self.up
        sid = self._count(msg)
        if sid is None:
            up.unknown_sender += 1
            if up.unknown_sender <= 10 or up.unknown_sender % 1000 == 0:  # a flood stays quiet
                log.warning("actor: payload on %r from no configured Sensor (%d bytes; %d so "
                            "far)", msg.key, len(msg.payload), up.unknown_sender)
            return None, None
        try:
            verdict = self.logic.receive(msg.key, msg.payload)
        except Exception as e:  # untrusted bytes must never stop the Actor
            up.receive_errors += 1
            log.warning("actor: payload on %r could not be handled: %s", msg.key, e)
            return sid, None
        if verdict is Verdict.ACCEPTED:
            if self.payload_log is not None and not self.replaying:
                self.payload_log.payload(self.logic.round, msg.key, msg.payload)
            per = up.round_bits.setdefault(self.logic.round, {})
            per[sid] = per.get(sid, 0) + 8 * len(msg.payload)
        return sid, verdict

    def logged_counts(self) -> dict[str, int]:
        """What was not accepted so far, by name, and the uplink's wire totals (every
        message, accepted or not: ``uplink_*`` and ``received_bits/<sensor>``); kept in
        the payload log's end records, so a restarted Actor loses none of them."""
        up = self.up
        counts = {v.value: self.logic.stats.verdicts[v] for v in Verdict
                  if v is not Verdict.ACCEPTED}
        counts["unknown_sender"] = up.unknown_sender
        counts["receive_errors"] = up.receive_errors
        counts["uplink_messages"] = up.messages
        counts["uplink_payload_bytes"] = up.payload_bytes
        counts["uplink_framing_bytes"] = up.framing_bytes
        for sid in self.ids:
            counts[f"received_bits/{sid}"] = int(up.received_bits[sid])
        return counts

    def restore_logged_counts(self, counts: dict[str, int]) -> None:
        """Carry on the counters a crashed Actor logged (inverse of :meth:`logged_counts`;
        called once the logged rounds are replayed, so the wire totals replace what the
        replay counted, which was only the accepted share). Names an older log lacks keep
        the replayed values."""
        up = self.up
        for v in Verdict:
            if v is not Verdict.ACCEPTED and v.value in counts:
                self.logic.stats.verdicts[v] = counts[v.value]
        up.unknown_sender = counts.get("unknown_sender", up.unknown_sender)
        up.receive_errors = counts.get("receive_errors", up.receive_errors)
        up.messages = counts.get("uplink_messages", up.messages)
        up.payload_bytes = counts.get("uplink_payload_bytes", up.payload_bytes)
        up.framing_bytes = counts.get("uplink_framing_bytes", up.framing_bytes)
        for sid in self.ids:
            key = f"received_bits/{sid}"
            if key in counts:
                up.received_bits[sid] = counts[key]

    def _count(self, msg: Message) -> int | None:
        """Count one uplink message's bytes; the configured Sensor it came from, if any."""
        up = self.up
        up.messages += 1
        up.payload_bytes += len(msg.payload)
        if self.framing is not None:
            up.framing_bytes += self.framing(msg.key, len(msg.payload))
        sid = sensor_id_from_key(msg.key)
        if sid is None or sid not in self.starts:
            return None
        up.received_bits[sid] += 8 * len(msg.payload)
        return sid

    def wait_round(self, timing: RoundTiming, published: float) -> None:
        """Take payloads until every active Sensor's is in, the missing ones are gone, or
        ``round_deadline_s`` passed since ``published`` (clock seconds)."""
        clock = self.clock
        pending = set(timing.active) - set(timing.arrivals)  # minus those replayed from the log
        deadline = published + self.mission.round_deadline_s
        while pending and not self.stop.is_set():
            now = clock.now()
            if now >= deadline:
                timing.deadline_hit = True
                log.warning("actor: round %d deadline passed without Sensors %s",
                            timing.t, sorted(pending))
                break
            msg = clock.receive(self.uplink, min(self.poll_s, deadline - now))
            if msg is not None:
                arrived = clock.now() - published
                sid, verdict = self.take(msg)
                if verdict is Verdict.ACCEPTED and sid in pending:
                    pending.discard(sid)
                    timing.arrivals[sid] = arrived
            # dropped mid-round: its token went (killed, or its lease expired); also one that
            # had already delivered, so a kill and a restart within one round are both seen
            gone = set(timing.active) - timing.dropped.keys() - self.alive_ids()
            if gone:
                timing.dropped.update({s: clock.now() for s in gone})
                pending -= gone
        timing.wait_s = clock.now() - published

    # -- rounds (the Exchange of actor.rounds.run_rounds) -------------------------
    def _resuming(self, t: int) -> bool:
        return self.open_round is not None and self.open_round.t == t

    def stopped(self, t: int) -> bool:
        return self.stop.is_set()

    def active(self, t: int) -> list[int]:
        """The Sensors whose token is alive, while ``t <= T`` (of an open round: its own)."""
        alive = self.alive_ids() if t <= self.params.T else set()
        if self._resuming(t):
            alive = set(self.open_round.active)  # the plan of this round may be out already
        elif t <= self.params.T:
            self._track(t, self.alive_before, alive)
            self.alive_before = alive
        return [s for s in self.ids if s in alive]

    def exchange(self, node: ActorNode, plan: PlanMessage, active: list[int]) -> None:
        """Log the round's start, publish the plan, wait for the round's payloads."""
        t = plan.t
        self.view.planned(t, plan.path)
        if not active:
            if self.payload_log is not None and not self._resuming(t):
                self.payload_log.begin_round(t, [], sync=False)
            return
        timing = RoundTiming(t=t, active=active, plan_s=node.plan_s, wait_s=0.0)
        if self._resuming(t):
            resume_open_round(self, self.open_round, timing)
        elif self.payload_log is not None:
            self.payload_log.begin_round(t, active)  # fsync'd before the plan goes out
        published = self.clock.now()
        node.publish_plan(plan, len(active))
        timing.published_at = published
        if self.comm_start is None:
            self.comm_start = published
        self.wait_round(timing, published)
        for sid in sorted(self.alive_before & timing.dropped.keys()):
            self._left(t, sid, timing.dropped[sid], "during")
            self.alive_before.discard(sid)  # back by the next round: it joins again
        self.round_timing = timing

    def after_round(self, node: ActorNode, t: int, active: list[int]) -> None:
        """Keep the round's timing, log its end, report progress."""
        if active:
            self.comm_end = self.clock.now()
            self.timing.append(self.round_timing)
        if self.payload_log is not None:
            self.payload_log.end_round(t, self.logic.position, self.logged_counts())
        self.view.closed(t, active)
        self._report(t, active)

    def run(self) -> tuple[int, float]:
        """Join, replay a recovered log, run the rounds, end the mission; returns
        (steps, communication wall time in clock seconds)."""
        if self.ids:
            self.wait_join()
        self.node.observe_here()
        self.alive_before = set(self.ids) - set(self.missing_at_start)
        t = 0
        if self.recovered:
            t, self.open_round, self.alive_before = replay_rounds(self, self.recovered)
        t = run_rounds(self.node, self, t=t)
        if self.ids:
            self.end_mission(t)
        self._drain_late()
        start, end = self.comm_start, self.comm_end
        return t, (end - start) if start is not None and end is not None else 0.0

    def end_mission(self, t: int) -> None:
        """Publish the done plan; wait (bounded) until every Sensor acknowledged by leaving.

        A Sensor flushes before it closes, so once its token is gone every payload it
        sent (the one it was still computing when the mission ended included) is here.
        """
        self.node.publish_done(t)
        if self.bus.flush(2.0) is False:
            log.warning("actor: not every peer acknowledged the done plan")
        clock = self.clock
        deadline = clock.now() + self.mission.round_deadline_s
        while self.alive_ids() and clock.now() < deadline:
            clock.sleep(0.005)
        if self.alive_ids():
            log.warning("actor: Sensors %s still present after the done plan",
                        sorted(self.alive_ids()))

    def _drain_late(self) -> None:
        """Count what arrived after the last round (the flush made sure it is all here)."""
        for msg in self.uplink.drain():
            self.up.late_after_end += 1
            self._count(msg)

    def _report(self, t: int, active: list[int]) -> None:
        if self.progress is None:
            return
        accepted = len(self.timing[-1].arrivals) if active and self.timing else 0
        self.progress({"t": t, "active": len(active), "accepted": accepted,
                       "actor": list(self.logic.position), "at_goal": self.logic.at_goal})


def reached_at(endpoints: list[str]) -> str:
    """The join timeout's note: where the Sensors reach this Actor; the TLS hint with a
    ``tls/`` endpoint only."""
    if not endpoints:
        return ""
    tls = any(e.startswith("tls/") for e in endpoints)
    return f"; Sensors reach this Actor at {', '.join(endpoints)}" + (
        "; a Sensor that cannot reach it over tls/ says why in its own log" if tls else "")


def run_actor(mission: Mission, bus: Bus, *, stop: threading.Event | None = None,
              progress: Callable[[dict[str, Any]], None] | None = None,
              framing: Framing | None = None, record: bool = True,
              baseline: bool = True, payload_log: PayloadLog | None = None,
              recovered: list[LoggedRound] | None = None,
              clock: Clock | None = None, endpoints: Sequence[str] = (),
              view: bool = True) -> ActorRun:
    """Run the whole mission as the Actor on ``bus`` (the caller owns and closes it).

    Round ``t``, after waiting up to ``join_timeout_s`` for every Sensor's presence token:
    ``active`` = the Sensors whose token is alive, while ``t <= T``; the plan is published
    on ``p`` and the Actor waits until every active Sensor's payload of round ``t`` was
    accepted, every missing one is dead, or ``round_deadline_s`` passed (a late payload is
    STALE next round; a malformed one is counted and logged, never raised); then
    ``close_round``, ``advance``, ``observe``, until the goal or ``max_actor_steps``. At
    the end it publishes the done plan, flushes and waits (bounded by the round deadline)
    for every Sensor's token to go.

    The summary has every key of ``tde sim --json`` (``uninformed_cost`` from an
    in-process Uninformed run on the same map when ``baseline``, :mod:`actor.baseline`) plus
    ``verdicts``, ``wire``, ``links`` and ``runtime``. With ``payload_log`` every
    accepted payload and round is logged (actor/payload_log.py); ``recovered`` (the
    rounds of an existing log) are replayed first (actor/replay.py). ``clock`` times
    every wait (default: the system's; :class:`~common.transport.clock.VirtualClock` in
    tests). ``endpoints`` (where the Sensors reach this Actor) only go into the log lines.
    ``view``: publish each round's view on ``v`` for ``tde view`` (actor/view_publisher.py).
    """
    rt = ActorRuntime(mission, bus, stop=stop, progress=progress, framing=framing,
                      payload_log=payload_log, recovered=recovered, clock=clock,
                      endpoints=endpoints, view=view)
    bus.declare_token(ACTOR_PRESENCE_KEY)
    steps, span = rt.run()
    res = rt.node.result(rt.method.name, steps, record=record)
    rt.view.ended(res, rt.stop.is_set())
    p = mission.params
    base_cost = uninformed_cost(rt.grid, p) if baseline else None
    summary = {
        **res.summary(), "uninformed_cost": base_cost,
        "cost_ratio": res.cost / base_cost if base_cost else None, "seed": mission.seed,
        "map": rt.grid.source, "start": list(p.start), "goal": list(p.goal),
        **runtime_extras(rt, span),
    }
    return ActorRun(result=res, summary=summary, timing=rt.timing)

"""Crash recovery of the Actor: replay its payload log through the node logic.

A restarted Actor (``tde actor --log FILE`` with an existing log) re-runs every closed round
of the log through the same round driver as the live rounds (:func:`replay_rounds`, the
log as the :class:`~actor.rounds.Exchange`); the node logic is deterministic,
so the state after the replay is the state before the crash, and a round's logged position
that differs from the replayed one is a :class:`ReplayError`. A round begun but not closed
is resumed live (:func:`resume_open_round`). The guarantees: ``docs/faults.md``, "The
Actor's payload log".
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from actor.node import Verdict
from actor.payload_log import (
    LogContents,
    LoggedRound,
    PayloadLog,
    PayloadLogError,
    logged_rounds,
    mission_digest,
)
from actor.rounds import ActorNode, Exchange, run_rounds
from actor.runtime_report import RoundTiming
from common.messages import PlanMessage
from common.params import Params
from common.transport.bus import Message

if TYPE_CHECKING:
    from common.mission import Mission

log = logging.getLogger("tde.actor")


class ReplayError(PayloadLogError):
    """The payload log does not replay to the state it records."""


def digest_of(mission: Mission) -> str:
    """The fingerprint a log must carry to be replayed for ``mission``."""
    return mission_digest(mission.run_params(), mission.method, mission.direction,
                          mission.sensor_ids, sorted(mission.sensor_starts().items()),
                          mission.grid.shape, mission.grid.values.tobytes())


def open_payload_log(path: str | Path, mission: Mission
                     ) -> tuple[PayloadLog, list[LoggedRound], LogContents]:
    """Open (or create) the Actor's log for ``mission``; the rounds it already holds."""
    plog, contents = PayloadLog.open(path, digest_of(mission))
    try:
        rounds = logged_rounds(contents)
    except PayloadLogError:
        plog.close()
        raise
    if rounds:
        log.warning("actor: recovering %d logged rounds (%d payloads) from %s%s", len(rounds),
                    sum(len(r.payloads) for r in rounds), path,
                    f"; {contents.skipped_bytes} torn bytes skipped"
                    if contents.skipped_bytes else "")
    return plog, rounds, contents


class LiveActor(Protocol):
    """What the replay needs of the live Actor (:class:`actor.runtime.ActorRuntime`)."""

    node: ActorNode
    params: Params
    ids: list[int]
    missing_at_start: list[int]
    timing: list[RoundTiming]
    recovery: dict[str, Any] | None
    replaying: bool

    def take(self, msg: Message) -> tuple[int | None, Verdict | None]: ...

    def restore_logged_counts(self, counts: dict[str, int]) -> None: ...


def _feed(rt: LiveActor, lr: LoggedRound) -> dict[int, float]:
    """Hand a logged round's payloads to the node logic; every one must be ACCEPTED again."""
    arrivals = {}
    rt.replaying = True
    try:
        for key, data in lr.payloads:
            sid, verdict = rt.take(Message(key, data))
            if verdict is not Verdict.ACCEPTED or sid is None:
                raise ReplayError(f"payload log: round {lr.t} payload on {key!r} replays as "
                                  f"{verdict.value if verdict else 'unhandled'}")
            arrivals[sid] = 0.0
    finally:
        rt.replaying = False
    return arrivals


class LoggedExchange(Exchange):
    """The closed rounds of a payload log as the rounds' exchange: each round's logged
    active Sensors and payloads, in the logged order; its logged end position checked."""

    def __init__(self, rt: LiveActor, closed: list[LoggedRound]) -> None:
        self.rt = rt
        self.by_t = {lr.t: lr for lr in closed}
        self.end = len(closed)
        self.last_active: set[int] = set(rt.ids) - set(rt.missing_at_start)

    def stopped(self, t: int) -> bool:
        return t >= self.end

    def active(self, t: int) -> list[int]:
        return list(self.by_t[t].active)

    def exchange(self, node: ActorNode, plan: PlanMessage, active: list[int]) -> None:
        if not active:
            return
        node.count_downlink(plan.encode(), len(active))
        timing = RoundTiming(t=plan.t, active=list(active), plan_s=0.0, wait_s=0.0,
                             replayed=True)
        timing.arrivals = _feed(self.rt, self.by_t[plan.t])
        self.rt.timing.append(timing)

    def after_round(self, node: ActorNode, t: int, active: list[int]) -> None:
        lr = self.by_t[t]
        if t <= self.rt.params.T:
            self.last_active = set(lr.active)
        if node.logic.position != lr.position:
            raise ReplayError(f"payload log: round {t} replays to {node.logic.position}, "
                              f"the log says {lr.position}")


def replay_rounds(rt: LiveActor, rounds_log: list[LoggedRound]
                  ) -> tuple[int, LoggedRound | None, set[int]]:
    """Re-run the closed rounds; (next round, the open round or None, last active set).

    Per round, through :func:`actor.rounds.run_rounds`: ``plan(t, active)`` with the logged
    active Sensors, ``receive`` of each logged payload in the logged order, ``close_round``,
    ``advance``, ``observe`` (the Actor's own observations re-derived from the mission map
    at the recomputed positions). The position logged at each round's end is checked
    against the replayed one (:class:`ReplayError` if they differ: the log is not of this
    mission or this code).
    """
    started = time.perf_counter()
    closed = [r for r in rounds_log if r.position is not None]
    if [r.t for r in closed] != list(range(len(closed))):
        raise ReplayError("payload log: its closed rounds are not 0, 1, 2, ... in order")
    logged = LoggedExchange(rt, closed)
    run_rounds(rt.node, logged)
    if closed and closed[-1].counts is not None:
        rt.restore_logged_counts(closed[-1].counts)
    open_round = rounds_log[-1] if rounds_log and rounds_log[-1].position is None else None
    rt.recovery = {
        "replayed_rounds": len(closed),
        "replayed_payloads": sum(len(r.payloads) for r in closed),
        "open_round": open_round.t if open_round else None,
        "open_round_payloads": len(open_round.payloads) if open_round else 0,
        "replay_s": time.perf_counter() - started,
    }
    log.warning("actor: replayed %d rounds in %.2f s; resuming at round %d", len(closed),
                rt.recovery["replay_s"], len(closed))
    return len(closed), open_round, logged.last_active


def resume_open_round(rt: LiveActor, lr: LoggedRound, timing: RoundTiming) -> None:
    """Take the open round's logged payloads as accepted before waiting for the others.

    The open round (the crash came while waiting for payloads) has its plan recomputed and
    published again. A Sensor that had answered that plan sends the same payload again
    (:meth:`sensor.node.SensorNode.handle`), so the round gets it; a copy already in the log
    is counted as a duplicate.
    """
    timing.arrivals.update(_feed(rt, lr))


def recovery_summary(contents: LogContents | None) -> dict[str, Any]:
    """What the log held when it was opened (for the summary)."""
    if contents is None:
        return {}
    return {"log_records": len(contents.records), "skipped_bytes": contents.skipped_bytes}


class CrashingLog:
    """Fault injection: a :class:`PayloadLog` that SIGKILLs its own process at a set point.

    ``point`` is ``"begin"`` (round ``t``'s begin record is fsync'd, its plan not yet
    published: nothing is in flight, so the restarted Actor's mission is the
    uninterrupted one) or ``"payload"`` (right after the first accepted payload of
    round ``t`` is written: the other Sensors' payloads of that round may be lost).
    Set by ``tde actor`` from ``TDE_FAULT_ACTOR_CRASH=point:t`` (tests only).
    """

    def __init__(self, inner: PayloadLog, point: str, t: int) -> None:
        if point not in ("begin", "payload"):
            raise PayloadLogError(f"TDE_FAULT_ACTOR_CRASH: unknown point {point!r}")
        self.inner, self.point, self.t = inner, point, t

    def _crash(self, point: str, t: int) -> None:
        if (point, t) == (self.point, self.t):
            import os
            import signal

            log.warning("actor: fault injection: SIGKILL at %s of round %d", point, t)
            os.kill(os.getpid(), signal.SIGKILL)

    def begin_round(self, t: int, active: list[int], *, sync: bool = True) -> None:
        self.inner.begin_round(t, active, sync=sync)
        if active:
            self._crash("begin", t)

    def payload(self, t: int, key: str, data: bytes) -> None:
        self.inner.payload(t, key, data)
        self._crash("payload", t)

    def end_round(self, t: int, position: tuple[int, int],
                  counts: dict[str, int] | None = None) -> None:
        self.inner.end_round(t, position, counts)

    def close(self) -> None:
        self.inner.close()


def fault_wrapped(plog: PayloadLog, spec: str | None) -> PayloadLog | CrashingLog:
    """``plog`` wrapped by :class:`CrashingLog` if ``spec`` (``point:t``) is set."""
    if not spec:
        return plog
    point, _, t = spec.partition(":")
    if not (t.isascii() and t.isdigit()):
        raise PayloadLogError(f"TDE_FAULT_ACTOR_CRASH: expected point:round, got {spec!r}")
    return CrashingLog(plog, point, int(t))

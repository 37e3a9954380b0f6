"""What an Actor run reports beyond ``tde sim``: per-round wall times, uplink counters.

:class:`RoundTiming` (one communicating round's wall times), :class:`UplinkCounts`
(everything that came in on ``s/*``) and :class:`ActorRun` are the records the rounds of
:mod:`actor.runtime` fill in; :func:`runtime_extras` turns a finished run (a
:class:`RunRecords`: what :class:`~actor.runtime.ActorRuntime` keeps) into the runtime's
additions to the summary (``verdicts``, ``wire``, ``links``, ``runtime``); the result
itself is :meth:`actor.rounds.ActorNode.result`'s. Bytes and bits as counted on the bus;
``framing`` adds the Zenoh-level bytes. Times in seconds unless named ``_ms``.
"""

from __future__ import annotations

import statistics
from collections import Counter
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

from actor.node import ActorLogic, Verdict
from actor.result import EpisodeResult
from actor.rounds import ActorNode, Framing
from common.mission import Mission


@dataclass
class RoundTiming:
    """Wall times of one communicating round (seconds; arrivals after the plan's publication)."""

    t: int
    active: list[int]
    plan_s: float
    wait_s: float
    published_at: float = 0.0  # time.monotonic() (system-wide on Linux)
    arrivals: dict[int, float] = field(default_factory=dict)
    deadline_hit: bool = False
    replayed: bool = False  # rebuilt from the payload log after a restart (no wall times)
    dropped: dict[int, float] = field(default_factory=dict)  # Sensor -> monotonic time dropped


@dataclass
class ActorRun:
    """Everything a run produced: the episode result, the summary, the per-round timings."""

    result: EpisodeResult
    summary: dict[str, Any]
    timing: list[RoundTiming]


@dataclass
class UplinkCounts:
    """Counters of everything that came in on ``s/*`` (any verdict)."""

    received_bits: Counter = field(default_factory=Counter)
    framing_bytes: int = 0
    messages: int = 0
    payload_bytes: int = 0
    unknown_sender: int = 0
    receive_errors: int = 0
    late_after_end: int = 0
    round_bits: dict[int, dict[int, int]] = field(default_factory=dict)


class RunRecords(Protocol):
    """What a finished Actor run kept (:class:`actor.runtime.ActorRuntime` has it all)."""

    mission: Mission
    ids: list[int]
    node: ActorNode
    logic: ActorLogic
    framing: Framing | None
    up: UplinkCounts
    timing: list[RoundTiming]
    membership: list[dict[str, Any]]
    missing_at_start: list[int]
    recovery: dict[str, Any] | None
    uplink: Any  # its ``dropped``: messages refused by the full inbox
    stop: Any  # its ``is_set()``: interrupted


def runtime_extras(rt: RunRecords, span: float) -> dict[str, Any]:
    """The runtime's additions to the `tde sim` summary (``span``: communication wall s)."""
    up, dl = rt.up, rt.node.downlink
    verdicts = {v.value: int(rt.logic.stats.verdicts[v]) for v in Verdict}
    framed = rt.framing is not None
    wire = {
        "uplink_messages": up.messages, "uplink_payload_bytes": up.payload_bytes,
        "uplink_payload_bits": 8 * up.payload_bytes,
        "uplink_framing_bytes": up.framing_bytes if framed else None,
        "uplink_zenoh_bytes": up.payload_bytes + up.framing_bytes if framed else None,
        "downlink_messages": dl[2], "downlink_payload_bytes": dl[0],
        "downlink_framing_bytes": dl[1] if framed else None,
        "downlink_zenoh_bytes": dl[0] + dl[1] if framed else None,
    }
    spans = [r.wait_s for r in rt.timing if not r.replayed]
    return {
        "verdicts": verdicts,
        "wire": wire,
        "links": {str(s): link_use(rt, s, span) for s in rt.ids},
        "runtime": {
            "rounds_communicated": len(rt.timing),
            "deadline_misses": sum(r.deadline_hit for r in rt.timing),
            "round_deadline_s": rt.mission.round_deadline_s,
            "round_wait_ms_median": 1e3 * statistics.median(spans) if spans else None,
            "communication_s": span,
            "missing_at_start": rt.missing_at_start,
            "start_mismatches": {str(s): list(c) for s, c in
                                 sorted(rt.logic.stats.start_mismatches.items())},
            "membership": rt.membership,
            "unknown_sender": up.unknown_sender,
            "receive_errors": up.receive_errors,
            "late_after_end": up.late_after_end,
            "inbox_dropped": rt.uplink.dropped,
            "interrupted": rt.stop.is_set(),
            "recovery": rt.recovery,
        },
    }


def link_use(rt: RunRecords, sid: int, span: float) -> dict[str, Any]:
    """Sensor ``sid``'s uplink against its budget: bits received and accepted, and the
    utilisation of its rate (bits / (bit/s * ``span`` s)) and of its bits per round."""
    cfg = rt.mission.link_of(sid)
    received = int(rt.up.received_bits[sid])
    out: dict[str, Any] = {
        "budget": asdict(cfg) if cfg.throttled else None,
        "received_bits": received,
        "accepted_bits": 8 * int(rt.logic.stats.payload_bytes[sid]),
        "accepted_messages": int(rt.logic.stats.messages[sid]),
        "rate_utilisation": None, "round_utilisation_mean": None,
        "round_utilisation_max": None,
    }
    if cfg.rate_bps is not None and span > 0:
        out["rate_utilisation"] = received / (cfg.rate_bps * span)
    if cfg.bits_per_round is not None and rt.timing:
        use = [rt.up.round_bits.get(r.t, {}).get(sid, 0) / cfg.bits_per_round
               for r in rt.timing if sid in r.active]
        if use:
            out["round_utilisation_mean"] = statistics.fmean(use)
            out["round_utilisation_max"] = max(use)
    return out

"""What the system observed of each injected fault: ``summary["faults"]`` of ``tde launch``.

From the Actor's own records (``runtime.membership`` and ``timing.json``'s mid-round
drops, stamped with ``time.monotonic()`` as the launcher's ``injected_at``), the payload
log (every payload the Actor accepted, by round and Sensor) and each Sensor's report (what
it sent; its link model's counts while a ``drop`` or ``rate`` fault was on). A value the
system did not observe is None (null). Field by field: ``docs/faults.md``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sim.launch_faults import FaultRecord

#: the kinds whose Sensor the Actor should drop, and take back
_DROPPING = ("kill", "freeze", "partition")


def accepted_rounds(log_path: Path) -> dict[int, set[int]] | None:
    """Sensor id -> the rounds of its payloads the Actor accepted, from the payload log."""
    from actor.payload_log import PayloadLogError, logged_rounds, read_log
    from common.messages import sensor_id_from_key

    try:
        rounds = logged_rounds(read_log(log_path))
    except (OSError, PayloadLogError):
        return None
    out: dict[int, set[int]] = {}
    for r in rounds:
        for key, _ in r.payloads:
            sid = sensor_id_from_key(key)
            if sid is not None:
                out.setdefault(sid, set()).add(r.t)
    return out


def _sensor_report(workdir: Path, sid: int) -> dict[str, Any] | None:
    try:
        return json.loads((workdir / "sensors" / f"sensor{sid}.json").read_text())
    except (OSError, ValueError):
        return None


def _events(summary: dict[str, Any], timing: list[dict[str, Any]], sid: int, kind: str
            ) -> list[tuple[float, int]]:
    """(at, round) of the Actor's ``left`` (with the mid-round drops) or ``joined`` events."""
    out = [(e["at"], e["t"]) for e in summary.get("runtime", {}).get("membership", [])
           if e.get("sensor") == sid and e.get("event") == kind]
    if kind == "left":
        out += [(r["dropped"][str(sid)], r["t"]) for r in timing
                if str(sid) in r.get("dropped", {})]
    return sorted(out)


def fault_entries(records: Sequence[FaultRecord], summary: dict[str, Any], workdir: Path,
                  log_path: Path | None, *, model_names: dict[int, str]) -> list[dict[str, Any]]:
    """One entry per fault (see the module); ``model_names``: record position -> the name
    of its change in the Sensor's link model (``fault #N`` of the children's mission)."""
    try:
        timing = json.loads((workdir / "timing.json").read_text())
    except (OSError, ValueError):
        timing = []
    accepted = accepted_rounds(log_path) if log_path is not None else None
    restarts = [r.injected_at for r in records
                if r.fault.kind == "restart-actor" and r.injected_at is not None]
    out = []
    for i, rec in enumerate(records):
        f = rec.fault
        entry: dict[str, Any] = {
            "index": f.index, "given_in": f.origin, "kind": f.kind, "sensor": f.sensor,
            "round": f.round, "mechanism": rec.mechanism, "injected_at": rec.injected_at,
            "ended_at": rec.ended_at, "restarted_at": rec.restarted_at,
            "detected_after_ms": None, "rejoined_round": None,
            "payloads_lost": _lost(rec, workdir, accepted, summary),
        }
        # the Actor that saw a Sensor fault before a restart-actor was killed: unobserved
        seen = rec.injected_at is not None and not any(x > rec.injected_at for x in restarts)
        if f.kind in _DROPPING and seen:
            left = [at for at, _ in _events(summary, timing, f.sensor, "left")
                    if at >= rec.injected_at]
            joined = [t for at, t in _events(summary, timing, f.sensor, "joined")
                      if at > rec.injected_at]
            entry["detected_after_ms"] = 1e3 * (left[0] - rec.injected_at) if left else None
            entry["rejoined_round"] = joined[0] if joined else None
        if f.kind == "restart-actor":
            entry["actor_restarted_after_s"] = (
                rec.actor_first_round_at - rec.injected_at
                if rec.actor_first_round_at is not None and rec.injected_at is not None else None)
        if f.kind in ("drop", "rate"):
            entry["link_model"] = _link_counts(workdir, f.sensor, model_names.get(i))
        out.append(entry)
    return out


def _lost(rec: FaultRecord, workdir: Path, accepted: dict[int, set[int]] | None,
          summary: dict[str, Any]) -> int | None:
    """Payloads the Sensor sent (its own report) that the Actor never accepted, from the
    fault's round on (a ``drop``: up to its last round). A SIGKILLed Sensor writes no
    report: for ``kill`` only what the restarted one sent counts (None without a restart)."""
    f = rec.fault
    if rec.injected_at is None or accepted is None:
        return None
    if f.kind == "kill" and rec.restarted_at is None:
        return None
    if f.kind == "restart-actor":
        ids, first = [int(s) for s in summary.get("sensors", {})], f.round - 1
    else:
        ids, first = [f.sensor], (0 if f.kind == "kill" else f.round)
    last = f.until_round if f.kind == "drop" and f.until_round is not None else 1 << 30
    lost = 0
    for sid in ids:
        rep = _sensor_report(workdir, sid)
        if rep is None:
            return None
        sent = {r["t"] for r in rep["rounds"] if first <= r["t"] <= last}
        lost += len(sent - accepted.get(sid, set()))
    return lost


def _link_counts(workdir: Path, sid: int | None, name: str | None) -> dict[str, Any] | None:
    """The Sensor's link model while the fault was on: payloads offered, dropped (by
    reason); None with ``--netns`` (no model change) or without the Sensor's report."""
    rep = _sensor_report(workdir, sid) if sid is not None else None
    if rep is None or name is None or not rep.get("link"):
        return None
    for entry in rep["link"].get("faults", []):
        if entry["name"] == name:
            return {k: entry[k] for k in ("offered", "dropped", "dropped_by")}
    return None


def faults_block(entries: Sequence[dict[str, Any]]) -> str:
    """The short block ``tde launch`` prints after the summary line."""
    lines = [f"faults ({len(entries)}):"]
    for e in entries:
        who = f"Sensor {e['sensor']}" if e["sensor"] is not None else "the Actor"
        parts = [f"  #{e['index']} {e['kind']} {who} at round {e['round']}"]
        if e["injected_at"] is None:
            lines.append(parts[0] + ": never injected (the mission ended first)")
            continue
        parts.append(f"via {e['mechanism']}")
        if e["detected_after_ms"] is not None:
            parts.append(f"detected after {e['detected_after_ms']:.0f} ms")
        if e["rejoined_round"] is not None:
            parts.append(f"rejoined at round {e['rejoined_round']}")
        if e.get("actor_restarted_after_s") is not None:
            parts.append(f"Actor back after {e['actor_restarted_after_s']:.2f} s")
        if e.get("link_model"):
            lm = e["link_model"]
            parts.append(f"link model dropped {lm['dropped']} of {lm['offered']}")
        lost = e["payloads_lost"]
        parts.append(f"payloads lost {'unknown' if lost is None else lost}")
        lines.append(parts[0] + ": " + ", ".join(parts[1:]))
    return "\n".join(lines)

"""The fault table of a mission: ``[[fault]]`` entries and ``tde launch --fault SPEC``.

A :class:`Fault` is data: what to do to whom at which round. ``tde launch`` injects them
(``sim/launch_faults.py``); a Sensor applies its own ``drop`` and ``rate`` entries to its
link model (``sensor/runtime.py``). "At round R" means: when the Actor reports that round
R - 1 has closed (its ``ROUND`` line). Every bad field raises
:class:`~common.mission.fields.MissionError` naming the file (or ``--fault``), the entry's
index and the field. The user guide: ``docs/faults.md``. No transport imports here.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

from common.mission.fields import FieldReader, MissionError, check_keys
from common.tomlfile import toml_value

MAX_ID = 255  # the codec's one-byte Sensor id (common.mission.tables.MAX_SENSORS)

#: every kind and the fields it takes besides ``kind``, ``sensor`` and ``round``
KINDS: dict[str, frozenset[str]] = {
    "kill": frozenset({"restart_after_s", "restart_round"}),
    "freeze": frozenset({"duration_s"}),
    "drop": frozenset({"percent", "until_round"}),
    "partition": frozenset({"duration_s"}),
    "restart-actor": frozenset(),
    "rate": frozenset({"rate_bps", "burst_bits", "bits_per_round"}),
}
#: the kinds a Sensor's link model applies (without --netns)
LINK_KINDS = ("drop", "rate")
_REQUIRED = {"freeze": ("duration_s",), "drop": ("percent",), "partition": ("duration_s",)}


@dataclass(frozen=True, kw_only=True)
class Fault:
    """One fault. Units: seconds, percent, bit/s and bits (as ``[link]``).

    ``sensor`` is None only for ``restart-actor``. ``origin`` is where it was given (the
    mission file, or ``--fault``) and ``index`` its 1-based place there.
    """

    kind: str
    round: int
    sensor: int | None = None
    origin: str = "--fault"
    index: int = 1
    restart_after_s: float | None = None
    restart_round: int | None = None
    duration_s: float | None = None
    percent: float | None = None
    until_round: int | None = None
    rate_bps: float | None = None
    burst_bits: int | None = None
    bits_per_round: int | None = None

    @property
    def link_fields(self) -> dict[str, Any]:
        """A ``rate`` fault's new link fields (the others keep the Sensor's values)."""
        return {k: getattr(self, k) for k in KINDS["rate"] if getattr(self, k) is not None}

    def active_at(self, t: int) -> bool:
        """Whether a ``drop`` fault is on in round ``t`` (a ``rate`` one: from its round on)."""
        end = self.until_round if self.kind == "drop" else None
        return t >= self.round and (end is None or t <= end)

    def table(self) -> dict[str, Any]:
        """The fault as a ``[[fault]]`` table (the fields that are set)."""
        out: dict[str, Any] = {"kind": self.kind}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name not in ("kind", "origin", "index") and v is not None:
                out[f.name] = v
        return out


def fault_entry(item: Any, source: str, where: str, index: int) -> Fault:
    """One ``[[fault]]`` table as a :class:`Fault`; MissionError naming ``where`` and the field."""
    if not isinstance(item, dict):
        raise MissionError(f"{source}: {where} must be a table")
    if "kind" not in item:
        raise MissionError(f"{source}: {where}: field 'kind' is required "
                           f"(one of {', '.join(KINDS)})")
    r = FieldReader(source, where, item)
    kind = r.choice("kind", tuple(KINDS), "kill")
    own = KINDS[kind]
    known = {"kind", "round", *own} | ({"sensor"} if kind != "restart-actor" else set())
    check_keys(item, known, source, f"{where} ({kind})")
    for key in ("round", *_REQUIRED.get(kind, ()), *(("sensor",) if "sensor" in known else ())):
        if key not in item:
            raise MissionError(f"{source}: {where}: field {key!r} is required for {kind!r}")
    kw: dict[str, Any] = {"kind": kind, "origin": source, "index": index,
                          "round": r.integer("round", None, lo=1, hi=1 << 20),
                          "sensor": r.integer("sensor", None, lo=1, hi=MAX_ID)}
    for key in ("restart_after_s", "duration_s", "rate_bps"):
        if key in own:
            kw[key] = r.number(key, None, positive=True)
    for key in ("restart_round", "until_round"):
        if key in own:
            kw[key] = r.integer(key, None, lo=kw["round"] + (key == "restart_round"),
                                hi=1 << 20)
    for key in ("burst_bits", "bits_per_round"):
        if key in own:
            kw[key] = r.integer(key, None, lo=1)
    if "percent" in own:
        kw["percent"] = r.number("percent", None, positive=True)
        if kw["percent"] > 100:
            raise r.fail("percent", "must lie in (0, 100]")
    fault = Fault(**kw)
    _check_combination(fault, source, where)
    return fault


def _check_combination(f: Fault, source: str, where: str) -> None:
    if f.restart_after_s is not None and f.restart_round is not None:
        raise MissionError(f"{source}: {where}: fields 'restart_after_s' and 'restart_round' "
                           "exclude each other (restart after S seconds, or at round R2)")
    if f.kind == "rate" and not f.link_fields:
        raise MissionError(f"{source}: {where}: a 'rate' fault needs at least one of "
                           "'rate_bps', 'burst_bits', 'bits_per_round'")


def faults_table(items: Any, source: str) -> tuple[Fault, ...]:
    """The ``[[fault]]`` array of a mission file, entries numbered 1, 2, ..."""
    if not isinstance(items, list):
        raise MissionError(f"{source}: [[fault]] must be an array of tables")
    return tuple(fault_entry(item, source, f"[[fault]] #{n}", n)
                 for n, item in enumerate(items, start=1))


def parse_fault_spec(text: str, index: int) -> Fault:
    """``--fault KIND:key=value,...`` (e.g. ``kill:sensor=2,round=5,restart_after_s=3``):
    the fields of ``[[fault]]``, each value read as a TOML value."""
    where = f"#{index} ({text!r})"
    kind, sep, rest = text.partition(":")
    item: dict[str, Any] = {"kind": kind.strip()}
    for part in filter(None, (p.strip() for p in rest.split(","))):
        key, eq, value = part.partition("=")
        if not eq or not key.strip():
            raise MissionError(f"--fault: {where}: {part!r} is not KEY=VALUE "
                               f"(the form is KIND:key=value,key=value)")
        if key.strip() in item:
            raise MissionError(f"--fault: {where}: field {key.strip()!r} given twice")
        item[key.strip()] = toml_value(value.strip())
    if not sep and kind.strip() not in KINDS:
        raise MissionError(f"--fault: {where}: expected KIND:key=value,... with KIND one of "
                           f"{', '.join(KINDS)}")
    return fault_entry(item, "--fault", where, index)


def cli_faults(specs: Sequence[str]) -> tuple[Fault, ...]:
    """Every ``--fault`` of a command line, numbered 1, 2, ... in their order."""
    return tuple(parse_fault_spec(s, n) for n, s in enumerate(specs, start=1))


def check_faults(faults: Sequence[Fault], sensor_ids: Sequence[int], last_round: int,
                 actor_lost_s: float) -> None:
    """What needs the mission: each Sensor fault names one of its Sensors, at a round <= T
    (after T no Sensor takes part), and a partition ends before the Sensor gives up."""
    for f in faults:
        where = f"{f.origin}: {'[[fault]] ' if f.origin != '--fault' else ''}#{f.index} ({f.kind})"
        if f.sensor is not None and f.sensor not in sensor_ids:
            raise MissionError(f"{where}: field 'sensor' {f.sensor} is not a Sensor of this "
                               f"mission (ids {list(sensor_ids)})")
        if f.sensor is not None and f.round > last_round:
            raise MissionError(f"{where}: field 'round' {f.round} is past T = {last_round}, "
                               "the last round the Sensors take part in")
        if f.kind == "partition" and f.duration_s is not None and f.duration_s >= actor_lost_s:
            raise MissionError(f"{where}: field 'duration_s' {f.duration_s:g} must be below "
                               f"actor_lost_s = {actor_lost_s:g}, or the Sensor gives up")


def link_faults_of(faults: Sequence[Fault], sensor_id: int) -> tuple[Fault, ...]:
    """Sensor ``sensor_id``'s ``drop`` and ``rate`` faults, in table order."""
    return tuple(f for f in faults if f.sensor == sensor_id and f.kind in LINK_KINDS)


def faults_as_tables(faults: Sequence[Fault]) -> list[Mapping[str, Any]]:
    """The ``[[fault]]`` array that reads back as ``faults``."""
    return [f.table() for f in faults]

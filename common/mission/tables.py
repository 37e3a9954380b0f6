"""The mission file's tables other than [mission] and [params]: ``[link]`` and each
Sensor's ``link`` (:class:`LinkConfig`), ``[[sensor]]`` (:class:`SensorEntry`),
``[network]`` (:class:`NetworkConfig`) and ``[vehicles]`` (:class:`VehiclesConfig`),
with their readers. Every fault raises :class:`common.mission.fields.MissionError` naming
the file, the table and the field; :mod:`common.mission` assembles the mission.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

from common.grid import Cell
from common.mission.fields import FieldReader, MissionError, check_keys
from common.transport.link_model import LinkBudget, LinkBudgetError
from common.vehicle_limits import DEFAULT_MAX_ALT_M, DEFAULT_PHYSICS_DT_S, MAX_SPEEDUP, MAX_STEP_S

MAX_SENSORS = 255  # the codec's header carries the Sensor id in one byte


@dataclass(frozen=True, kw_only=True)
class LinkConfig:
    """A Sensor -> Actor link budget (payload bits; see common.transport.link_model)."""

    rate_bps: float | None = None
    burst_bits: int | None = None
    bits_per_round: int | None = None
    max_delay_s: float = 1.0
    fit_templates: bool = False

    @property
    def throttled(self) -> bool:
        return self.rate_bps is not None or self.bits_per_round is not None

    def budget(self) -> LinkBudget | None:
        """The link model's budget, or None for an unthrottled link."""
        if not self.throttled:
            return None
        return LinkBudget(rate_bps=self.rate_bps, burst_bits=self.burst_bits,
                          bits_per_round=self.bits_per_round, max_delay_s=self.max_delay_s)

    def max_payload_bits(self) -> int | None:
        """The largest payload (bits) that can ever pass: min(bits_per_round, burst_bits)."""
        limits = [v for v in (self.bits_per_round, self.burst_bits) if v is not None]
        return min(limits) if limits else None


@dataclass(frozen=True, kw_only=True)
class SensorEntry:
    """A refinement of one Sensor: its start cell and/or its own link."""

    start: Cell | None = None
    link: LinkConfig | None = None


@dataclass(frozen=True, kw_only=True)
class NetworkConfig:
    """Zenoh endpoints: the Actor listens, every Sensor dials (flags and json5 files override)."""

    actor_listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    sensor_connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    lease_ms: int = 1000


@dataclass(frozen=True, kw_only=True)
class VehiclesConfig:
    """One simulated MAVLink copter per Sensor, whose home is the Sensor's start cell."""

    enabled: bool = False
    lockstep: bool = True
    speedup: float = 10.0  # simulated s per wall s, real-time mode only
    cell_size_m: float = 5.0
    altitude_m: float = 10.0
    move_timeout_s: float = 30.0  # vehicle seconds per one-cell move
    lockstep_step_s: float = 0.2  # vehicle seconds per TDE_STEP request



def network_table(t: Mapping[str, Any], source: str) -> NetworkConfig:
    check_keys(t, {"actor_listen", "sensor_connect", "lease_ms"}, source, "[network]")
    r = FieldReader(source, "[network]", t)
    d = NetworkConfig()
    return NetworkConfig(
        actor_listen=r.endpoints("actor_listen", d.actor_listen),
        sensor_connect=r.endpoints("sensor_connect", d.sensor_connect),
        lease_ms=r.integer("lease_ms", d.lease_ms, lo=100, hi=3_600_000),
    )


def link_table(t: Mapping[str, Any], source: str, where: str) -> LinkConfig:
    check_keys(t, set(LinkConfig.__dataclass_fields__), source, where)
    r = FieldReader(source, where, t)
    cfg = LinkConfig(
        rate_bps=r.number("rate_bps", None, positive=True),
        burst_bits=r.integer("burst_bits", None, lo=1),
        bits_per_round=r.integer("bits_per_round", None, lo=1),
        max_delay_s=r.number("max_delay_s", 1.0, positive=False),
        fit_templates=r.boolean("fit_templates", False),
    )
    try:
        cfg.budget()
    except LinkBudgetError as e:
        raise MissionError(f"{source}: {where} {e}") from None
    return cfg


def vehicles_table(t: Mapping[str, Any], source: str) -> VehiclesConfig:
    """The [vehicles] table, checked against the vehicles ``tde launch`` starts (default
    ``tde vehicle`` settings): the altitude within their altitude fence, a lockstep step of
    at least one of their physics steps (and at most one TDE_STEP), a speed-up they accept."""
    check_keys(t, set(VehiclesConfig.__dataclass_fields__), source, "[vehicles]")
    r = FieldReader(source, "[vehicles]", t)
    cfg = VehiclesConfig(**{
        k: r.boolean(k, v) if isinstance(v, bool) else r.number(k, v, positive=True)
        for k, v in asdict(VehiclesConfig()).items()
    })
    fence, dt = DEFAULT_MAX_ALT_M, DEFAULT_PHYSICS_DT_S  # those of the vehicles launched
    limits = {
        "altitude_m": (cfg.altitude_m <= fence,
                       f"must be at most {fence:g} m, the altitude fence of the "
                       f"vehicles tde launch starts (every takeoff above it is refused)"),
        "lockstep_step_s": (dt <= cfg.lockstep_step_s <= MAX_STEP_S,
                            f"must lie in [{dt:g}, {MAX_STEP_S:g}] s: at "
                            f"least one physics step of the vehicles, at most one TDE_STEP"),
        "speedup": (cfg.speedup <= MAX_SPEEDUP, f"must be at most {MAX_SPEEDUP:g}"),
    }
    for key, (ok, what) in limits.items():
        if not ok and key in t:
            raise r.fail(key, what)
    return cfg


def sensor_entries_of(items: Any, source: str, default_link: Mapping[str, Any]
                    ) -> dict[int, SensorEntry]:
    """The [[sensor]] tables; a Sensor's ``link`` fields override the [link] table's."""
    if not isinstance(items, list) or not all(isinstance(x, dict) for x in items):
        raise MissionError(f"{source}: [[sensor]] must be an array of tables")
    out: dict[int, SensorEntry] = {}
    for n, item in enumerate(items):
        where = f"[[sensor]] #{n + 1}"
        check_keys(item, {"id", "start", "link"}, source, where)
        r = FieldReader(source, where, item)
        if "id" not in item:
            raise MissionError(f"{source}: {where}: field 'id' is required")
        sid = r.integer("id", None, lo=1, hi=MAX_SENSORS)
        assert sid is not None
        if sid in out:
            raise MissionError(f"{source}: {where}: Sensor id {sid} appears twice")
        link = item.get("link")
        if link is not None and not isinstance(link, dict):
            raise MissionError(f"{source}: {where}: field 'link' must be a table")
        out[sid] = SensorEntry(
            start=r.cell("start"),
            link=link_table({**default_link, **link}, source, f"{where} link")
            if link is not None else None,
        )
    return out

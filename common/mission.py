"""The mission TOML shared by the Actor, every Sensor and ``tde launch``, validated up front.

One file describes a whole distributed mission: the map, the paper parameters
(``[params]``, which ``tde sim --config`` reads too), the method, the Sensors
with their starts and link budgets, the round deadline, the network and the
optional vehicles. Every process loads the same file plus the same
command-line overrides (:meth:`Mission.override`), so they agree without
talking. Every fault raises :class:`MissionError` naming the file, the table
and the field. The format, field by field: docs/runtime.md ("The mission
file") and the annotated example deploy/mission.toml.

Tables: ``[mission]`` (method, direction, seed, sensors, map, map_size, map_unknown,
round_deadline_s, join_timeout_s, actor_lost_s, inbox_capacity),
``[params]``, ``[network]`` (actor_listen, sensor_connect, lease_ms),
``[link]`` (rate_bps + burst_bits, bits_per_round, max_delay_s,
fit_templates), ``[[sensor]]`` (id, start, link: overrides [link] field by
field) and ``[vehicles]``. Link budgets count payload bits: 8 x the bytes a
Sensor publishes, header included; Zenoh's framing is counted apart.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from functools import cached_property
from pathlib import Path
from typing import Any

from common.grid import Cell, GridMap, window_fits
from common.link_model import LinkBudget, LinkBudgetError
from common.mission_fields import MissionError, _only, _Reader, _table, _toml_value
from common.params import ConfigError, Params
from common.tomlfile import read_toml

METHODS = ("uninformed", "tde", "greedy", "tde-single", "as", "fi")
SINGLE_SENSOR_METHODS = ("tde-single", "as", "fi")
MAX_SENSORS = 255  # the codec's header carries the Sensor id in one byte


@dataclass(frozen=True, kw_only=True)
class LinkConfig:
    """A Sensor -> Actor link budget (payload bits; see common.link_model)."""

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


@dataclass(frozen=True, kw_only=True)
class Mission:
    """A validated mission (see the module docstring for the file format)."""

    source: str = "<defaults>"
    base_dir: Path = field(default_factory=Path.cwd)
    method: str = "tde"
    direction: str = "cw"
    seed: int = 0
    n_sensors: int | None = None  # None: 3, or 1 for the single-Sensor methods
    sensor_entries: Mapping[int, SensorEntry] = field(default_factory=dict)
    link: LinkConfig = field(default_factory=LinkConfig)
    map: str = "default"
    map_size: tuple[int, int] | None = None
    map_unknown: float = 0.5  # value of a ROS map's unknown cells
    params: Params = field(default_factory=Params)
    round_deadline_s: float = 5.0
    join_timeout_s: float = 60.0
    actor_lost_s: float = 10.0
    inbox_capacity: int = 256
    network: NetworkConfig = field(default_factory=NetworkConfig)
    vehicles: VehiclesConfig = field(default_factory=VehiclesConfig)

    def __post_init__(self) -> None:
        _check_mission(self)

    # -- derived ---------------------------------------------------------------
    @property
    def sensor_count(self) -> int:
        if self.method == "uninformed":
            return 0
        if self.n_sensors is not None:
            return self.n_sensors
        return 1 if self.method in SINGLE_SENSOR_METHODS else 3

    @property
    def sensor_ids(self) -> list[int]:
        """Configured Sensor ids, 1..n."""
        return list(range(1, self.sensor_count + 1))

    def link_of(self, sensor_id: int) -> LinkConfig:
        entry = self.sensor_entries.get(sensor_id)
        return entry.link if entry is not None and entry.link is not None else self.link

    def run_params(self) -> Params:
        """The parameters the nodes run with (the method decides whether V is transmitted)."""
        from sim.methods import method

        return self.params.replace(transmit_variance=method(self.method).transmit_variance)

    @cached_property
    def grid(self) -> GridMap:
        """The mission map, loaded (and resampled) once."""
        from common.maps import default_map, load_map, resample

        if self.map == "default":
            grid = default_map()
            return resample(grid, self.map_size) if self.map_size else grid
        path = Path(self.map)
        path = path if path.is_absolute() else self.base_dir / path
        return load_map(path, size=self.map_size, unknown=self.map_unknown)

    def sensor_starts(self) -> dict[int, Cell]:
        """Each Sensor's start: its [[sensor]] start, else the one `tde sim --seed` draws."""
        from sim.experiments import episode_starts

        ids = self.sensor_ids
        if not ids:
            return {}
        drawn = episode_starts(self.seed, 0, len(ids), self.grid, self.params)
        starts = {}
        for i in ids:
            entry = self.sensor_entries.get(i)
            starts[i] = entry.start if entry is not None and entry.start else drawn[i - 1]
        return starts

    def check(self) -> None:
        """Check what needs the map: start and goal free and connected, Sensor views fit."""
        from common.maps import MapError, check_start_goal

        grid, p = self.grid, self.params
        try:
            check_start_goal(grid, p.start, p.goal, eps=p.eps, connectivity=p.connectivity)
        except MapError as e:  # name the mission file too: start/goal are [params] there
            raise MissionError(f"{self.source}: [params] start/goal: {e}") from None
        from common.codebook import CodebookError, default_codebook
        from common.codec import check_codebook_fits

        try:
            check_codebook_fits(p, default_codebook())
        except CodebookError as e:
            raise MissionError(f"{self.source}: [params]: {e}") from None
        for sid, cell in self.sensor_starts().items():
            if not window_fits(cell, (p.sensor_view, p.sensor_view), grid.shape):
                raise MissionError(
                    f"{self.source}: Sensor {sid} start {cell} is too close to the edge of the "
                    f"{grid.height}x{grid.width} map for a {p.sensor_view}x{p.sensor_view} view"
                )

    # -- overrides -------------------------------------------------------------
    def override(self, *, seed: int | None = None, sensors: int | None = None,
                 method: str | None = None, ell: int | None = None,
                 sets: tuple[str, ...] | list[str] = ()) -> Mission:
        """The mission with command-line overrides applied (``sets`` are ``KEY=VALUE`` params)."""
        changes: dict[str, Any] = {}
        if seed is not None:
            changes["seed"] = seed
        if sensors is not None:  # fewer Sensors than the file describes: drop the rest
            changes["n_sensors"] = sensors
            changes["sensor_entries"] = {i: e for i, e in self.sensor_entries.items()
                                         if i <= sensors}
        if method is not None:
            changes["method"] = method
        params = self.params
        overrides: dict[str, Any] = {}
        for item in sets:
            key, sep, value = item.partition("=")
            if not sep:
                raise MissionError(f"--set expects KEY=VALUE, got {item!r}")
            overrides[key.strip()] = _toml_value(value.strip())
        if ell is not None:
            overrides["ell"] = ell
        if overrides:
            merged = {k: getattr(params, k) for k in params.__dataclass_fields__}
            merged = {k: list(v) if isinstance(v, tuple) else v for k, v in merged.items()}
            try:
                params = Params.from_mapping({**merged, **overrides}, source="command line")
            except ConfigError as e:
                raise MissionError(str(e)) from None
            changes["params"] = params
        try:
            return replace(self, **changes)
        except ConfigError as e:
            raise MissionError(f"command line: {e}") from None


# ------------------------------------------------------------------ loading
_MISSION_KEYS = {"method", "direction", "seed", "sensors", "map", "map_size", "map_unknown",
                 "round_deadline_s",
                 "join_timeout_s", "actor_lost_s", "inbox_capacity"}
_TOP_KEYS = {"mission", "params", "network", "link", "sensor", "vehicles"}


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission TOML file (see the module docstring)."""
    p = Path(path)
    data = read_toml(p, MissionError, what="mission file")
    return mission_from_mapping(data, source=str(p), base_dir=p.resolve().parent)


def mission_from_mapping(
    data: Mapping[str, Any], *, source: str = "<mapping>", base_dir: Path | None = None
) -> Mission:
    """Build a :class:`Mission` from parsed TOML, naming ``source`` and the field in errors."""
    _only(data, _TOP_KEYS, source, "top level")
    m = _table(data, "mission", source)
    _only(m, _MISSION_KEYS, source, "[mission]")
    r = _Reader(source, "[mission]", m)
    kw: dict[str, Any] = {
        "source": source,
        "base_dir": base_dir or Path.cwd(),
        "method": r.choice("method", METHODS, "tde"),
        "direction": r.choice("direction", ("cw", "ccw"), "cw"),
        "seed": r.integer("seed", 0, lo=0),
        "n_sensors": r.integer("sensors", None, lo=0, hi=MAX_SENSORS),
        "map": r.string("map", "default"),
        "map_size": r.size("map_size"),
        "map_unknown": r.number("map_unknown", 0.5, positive=False),
        "round_deadline_s": r.number("round_deadline_s", 5.0, positive=True),
        "join_timeout_s": r.number("join_timeout_s", 60.0, positive=True),
        "actor_lost_s": r.number("actor_lost_s", 10.0, positive=True),
        "inbox_capacity": r.integer("inbox_capacity", 256, lo=1, hi=1 << 20),
    }
    params = data.get("params", {})
    if not isinstance(params, dict):
        raise MissionError(f"{source}: [params] must be a table")
    try:
        kw["params"] = Params.from_mapping(params, source=f"{source} [params]")
    except ConfigError as e:
        raise MissionError(str(e)) from None
    kw["network"] = _network(_table(data, "network", source), source)
    default_link = _table(data, "link", source)
    kw["link"] = _link(default_link, source, "[link]")
    kw["vehicles"] = _vehicles(_table(data, "vehicles", source), source)
    kw["sensor_entries"] = _sensor_entries(data.get("sensor", []), source, default_link)
    try:
        return Mission(**kw)
    except MissionError:
        raise
    except ConfigError as e:
        raise MissionError(f"{source}: {e}") from None


def _network(t: Mapping[str, Any], source: str) -> NetworkConfig:
    _only(t, {"actor_listen", "sensor_connect", "lease_ms"}, source, "[network]")
    r = _Reader(source, "[network]", t)
    d = NetworkConfig()
    return NetworkConfig(
        actor_listen=r.endpoints("actor_listen", d.actor_listen),
        sensor_connect=r.endpoints("sensor_connect", d.sensor_connect),
        lease_ms=r.integer("lease_ms", d.lease_ms, lo=100, hi=3_600_000),
    )


def _link(t: Mapping[str, Any], source: str, where: str) -> LinkConfig:
    _only(t, set(LinkConfig.__dataclass_fields__), source, where)
    r = _Reader(source, where, t)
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


def _vehicles(t: Mapping[str, Any], source: str) -> VehiclesConfig:
    """The [vehicles] table, checked against the vehicles ``tde launch`` starts (default
    ``tde vehicle`` settings): the altitude within their altitude fence, a lockstep step of
    at least one of their physics steps (and at most one TDE_STEP), a speed-up they accept."""
    from sim.vehicle.config import MAX_SPEEDUP, MAX_STEP_S, VehicleConfig

    _only(t, set(VehiclesConfig.__dataclass_fields__), source, "[vehicles]")
    r = _Reader(source, "[vehicles]", t)
    cfg = VehiclesConfig(**{
        k: r.boolean(k, v) if isinstance(v, bool) else r.number(k, v, positive=True)
        for k, v in asdict(VehiclesConfig()).items()
    })
    vehicle = VehicleConfig()
    limits = {
        "altitude_m": (cfg.altitude_m <= vehicle.max_alt_m,
                       f"must be at most {vehicle.max_alt_m:g} m, the altitude fence of the "
                       f"vehicles tde launch starts (every takeoff above it is refused)"),
        "lockstep_step_s": (vehicle.physics_dt_s <= cfg.lockstep_step_s <= MAX_STEP_S,
                            f"must lie in [{vehicle.physics_dt_s:g}, {MAX_STEP_S:g}] s: at "
                            f"least one physics step of the vehicles, at most one TDE_STEP"),
        "speedup": (cfg.speedup <= MAX_SPEEDUP, f"must be at most {MAX_SPEEDUP:g}"),
    }
    for key, (ok, what) in limits.items():
        if not ok and key in t:
            raise r._fail(key, what)
    return cfg


def _sensor_entries(items: Any, source: str, default_link: Mapping[str, Any]
                    ) -> dict[int, SensorEntry]:
    """The [[sensor]] tables; a Sensor's ``link`` fields override the [link] table's."""
    if not isinstance(items, list) or not all(isinstance(x, dict) for x in items):
        raise MissionError(f"{source}: [[sensor]] must be an array of tables")
    out: dict[int, SensorEntry] = {}
    for n, item in enumerate(items):
        where = f"[[sensor]] #{n + 1}"
        _only(item, {"id", "start", "link"}, source, where)
        r = _Reader(source, where, item)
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
            link=_link({**default_link, **link}, source, f"{where} link")
            if link is not None else None,
        )
    return out


def _check_mission(m: Mission) -> None:
    def fail(text: str) -> MissionError:
        return MissionError(f"{m.source}: {text}")

    if m.method not in METHODS:
        raise fail(f"[mission] field 'method' must be one of {METHODS}, got {m.method!r}")
    if not isinstance(m.seed, int) or isinstance(m.seed, bool) or m.seed < 0:
        raise fail(f"[mission] field 'seed' must be an integer >= 0, got {m.seed!r}")
    if not 0.0 <= m.map_unknown <= 1.0:
        raise fail(f"[mission] field 'map_unknown' must lie in [0, 1], got {m.map_unknown!r}")
    n = m.sensor_count
    if m.n_sensors is not None and not 0 <= m.n_sensors <= MAX_SENSORS:
        raise fail(f"[mission] field 'sensors' must lie in 0..{MAX_SENSORS}, got {m.n_sensors}")
    if m.method in SINGLE_SENSOR_METHODS and n != 1:
        raise fail(f"[mission] method {m.method!r} runs exactly 1 Sensor, but 'sensors' is {n}")
    extra = sorted(s for s in m.sensor_entries if s > n)
    if extra and m.method != "uninformed":
        raise fail(f"[[sensor]] id {extra[0]} is beyond the {n} Sensors of this mission "
                   f"(ids are 1..{n})")
    for sid in m.sensor_ids:
        lc = m.link_of(sid)
        fits = lc.max_payload_bits()
        if lc.fit_templates and fits is not None and fits < 8 * _smallest_payload(m):
            raise fail(f"Sensor {sid} link: fit_templates is set but no template's payload "
                       f"fits in {fits} bits")


def _smallest_payload(m: Mission) -> int:
    from common.codebook import default_codebook
    from common.codec import PayloadFormat

    fmt = PayloadFormat.from_params(m.run_params())
    return min(fmt.payload_bytes(t.k) for t in default_codebook().templates)

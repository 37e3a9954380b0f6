"""The mission TOML shared by the Actor, every Sensor and ``tde launch``, validated up front.

One file describes a whole distributed mission (map, ``[params]``, method, Sensors with
their starts and link budgets, deadlines, network, vehicles). Every process loads the same
file plus the same command-line overrides (:meth:`Mission.override`), so they agree
without talking. Every fault raises :class:`MissionError` naming the file, the table and
the field. The format, field by field: ``docs/runtime.md`` ("The mission file") and the
annotated example ``deploy/mission.toml``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

from common.grid import Cell, GridMap, window_fits
from common.methods import METHOD_NAMES, SINGLE_SENSOR_METHODS, method
from common.mission.faults import Fault, check_faults, faults_table, link_faults_of
from common.mission.fields import FieldReader, MissionError, check_keys, table_of
from common.mission.tables import (
    MAX_SENSORS,
    LinkConfig,
    NetworkConfig,
    SensorEntry,
    VehiclesConfig,
    link_table,
    network_table,
    sensor_entries_of,
    vehicles_table,
)
from common.params import ConfigError, Params
from common.tomlfile import read_toml, toml_value
from common.transport.link_model import LinkBudgetError

if TYPE_CHECKING:
    from common.mavlink.geo import GeoFrame

METHODS = METHOD_NAMES
__all__ = [
    "MAX_SENSORS",
    "METHODS",
    "SINGLE_SENSOR_METHODS",
    "Fault",
    "LinkConfig",
    "Mission",
    "MissionError",
    "NetworkConfig",
    "SensorEntry",
    "VehiclesConfig",
    "load_mission",
    "mission_from_mapping",
]


@dataclass(frozen=True, kw_only=True)
class Mission:
    """A validated mission (the file format: ``docs/runtime.md``, "The mission file").

    Tables: ``[mission]`` (method, direction, seed, sensors, map, map_size, map_unknown,
    round_deadline_s, join_timeout_s, actor_lost_s, inbox_capacity), ``[params]``
    (:class:`common.params.Params`, which ``tde sim --config`` reads too), ``[network]``
    (actor_listen, sensor_connect, lease_ms), ``[link]`` (rate_bps + burst_bits,
    bits_per_round, max_delay_s, fit_templates), ``[[sensor]]`` (id, start, link:
    overrides [link] field by field), ``[vehicles]`` and ``[[fault]]``
    (:mod:`common.mission.faults`). Link budgets count payload bits:
    8 x the bytes a Sensor publishes, header included; Zenoh's framing is counted apart.
    """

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
    faults: tuple[Fault, ...] = ()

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

    def link_faults(self, sensor_id: int) -> list[tuple[Fault, LinkConfig]]:
        """Sensor ``sensor_id``'s ``drop`` and ``rate`` faults in round order, each with the
        link in force from its round on (a ``rate`` fault's fields replace those of the link
        as it was; a ``drop`` leaves it)."""
        link = self.link_of(sensor_id)
        out = []
        for f in sorted(link_faults_of(self.faults, sensor_id), key=lambda f: f.round):
            if f.kind == "rate":
                link = replace(link, **f.link_fields)
            out.append((f, link))
        return out

    def run_params(self) -> Params:
        """The parameters the nodes run with (the method decides whether V is transmitted)."""
        return self.params.replace(transmit_variance=method(self.method).transmit_variance)

    @cached_property
    def grid(self) -> GridMap:
        """The mission map, loaded (and resampled) once."""
        from common.maps import default_map, load_map

        if self.map == "default":
            return default_map(self.map_size or 64)  # from the DEM at that size
        path = Path(self.map)
        path = path if path.is_absolute() else self.base_dir / path
        return load_map(path, size=self.map_size, unknown=self.map_unknown)

    def sensor_starts(self) -> dict[int, Cell]:
        """Each Sensor's start: its [[sensor]] start, else the one `tde sim --seed` draws."""
        from common.world import episode_starts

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

    def vehicle_geo(self, home: Cell) -> GeoFrame:
        """The :class:`common.mavlink.geo.GeoFrame` of a vehicle whose home is ``home``: this
        map, the [vehicles] cell size (GeoError if the map cannot be placed on the Earth)."""
        from common.mavlink.geo import GeoFrame

        return GeoFrame(map_shape=self.grid.shape, home_cell=home,
                        cell_size_m=self.vehicles.cell_size_m)

    def check_vehicles(self) -> None:
        """Check the [vehicles] geometry against the map: every Sensor's vehicle, whose home
        is its start cell, must be able to place the map on the Earth
        (:meth:`vehicle_geo`: at most ``MAX_MAP_EXTENT_M`` across)."""
        from common.mavlink.geo import GeoError

        for sid, cell in self.sensor_starts().items():
            try:
                self.vehicle_geo(cell)
            except GeoError as e:
                raise MissionError(f"{self.source}: [vehicles] field 'cell_size_m' "
                                   f"(Sensor {sid}'s vehicle): {e}") from None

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
            overrides[key.strip()] = toml_value(value.strip())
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
_TOP_KEYS = {"mission", "params", "network", "link", "sensor", "vehicles", "fault"}


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission TOML file (format: :class:`Mission`); MissionError."""
    p = Path(path)
    data = read_toml(p, MissionError, what="mission file")
    return mission_from_mapping(data, source=str(p), base_dir=p.resolve().parent)


def mission_from_mapping(
    data: Mapping[str, Any], *, source: str = "<mapping>", base_dir: Path | None = None
) -> Mission:
    """Build a :class:`Mission` from parsed TOML, naming ``source`` and the field in errors."""
    check_keys(data, _TOP_KEYS, source, "top level")
    m = table_of(data, "mission", source)
    check_keys(m, _MISSION_KEYS, source, "[mission]")
    r = FieldReader(source, "[mission]", m)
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
    kw["network"] = network_table(table_of(data, "network", source), source)
    default_link = table_of(data, "link", source)
    kw["link"] = link_table(default_link, source, "[link]")
    kw["vehicles"] = vehicles_table(table_of(data, "vehicles", source), source)
    kw["sensor_entries"] = sensor_entries_of(data.get("sensor", []), source, default_link)
    kw["faults"] = faults_table(data.get("fault", []), source)
    try:
        return Mission(**kw)
    except MissionError:
        raise
    except ConfigError as e:
        raise MissionError(f"{source}: {e}") from None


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
    check_faults(m.faults, m.sensor_ids, m.params.T, m.actor_lost_s)
    for sid in {f.sensor for f in m.faults if f.kind == "rate" and f.sensor in m.sensor_ids}:
        for f, link in m.link_faults(sid):
            try:
                link.budget()
            except LinkBudgetError as e:
                raise MissionError(f"{f.origin}: fault #{f.index} (rate): the link from round "
                                   f"{f.round} on: {e}") from None


def _smallest_payload(m: Mission) -> int:
    from common.codebook import default_codebook
    from common.codec import PayloadFormat

    fmt = PayloadFormat.from_params(m.run_params())
    return min(fmt.payload_bytes(t.k) for t in default_codebook().templates)

"""An episode as an MCAP file (``tde sim --record``, ``tde actor --record``) and read back
(``tde replay``).

Written by Foxglove's own SDK (the ``foxglove-sdk`` package: its MCAP writer and its
well-known messages, protobuf-encoded with the schemas it ships), so Foxglove opens the
file as it is: ``/map/true``, ``/map/estimate``, ``/map/uncertainty`` (``foxglove.Grid``,
FLOAT64, one cell per metre, ``x`` = column, ``y`` = row: row 0 at ``y = 0``), ``/scene``
(``foxglove.SceneUpdate`` per round: the Actor's route, its plan, each Sensor's trail),
``/actor/fix`` and ``/sensors/<i>/fix`` (``foxglove.LocationFix`` per round, cells to
lat/lon by :class:`common.mavlink.geo.GeoFrame`'s default home), ``/log``
(``foxglove.Log``); and tde's own JSON channels: ``/tde/episode`` (what the figures need
beyond the rounds, the maps included), ``/tde/rounds`` (one
:class:`actor.result.RoundRecord` per round) and ``/tde/summary`` (the summary dict), from
which :func:`read_recording` rebuilds the episode exactly, with the ``mcap`` library (no
protobuf decoding). Round ``t`` is logged at ``t`` seconds. Both libraries are imported
lazily (the ``record`` extra).
"""

from __future__ import annotations

import base64
import importlib.util
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from actor.diagnosis import RoundDiagnosis
from actor.result import EpisodeResult, RoundRecord
from common.errors import TdeError, UserError
from common.grid import Cell, GridMap

_NS = 1_000_000_000
_BLUE, _GREEN = (0.12, 0.47, 0.71, 1.0), (0.17, 0.63, 0.17, 1.0)
_SENSOR_RGB = ((0.84, 0.15, 0.16), (1.0, 0.5, 0.05), (0.58, 0.4, 0.74), (0.89, 0.47, 0.76))
_MISSING = "recording needs the foxglove-sdk and mcap libraries: pip install 'tde[record]'"


class RecordingError(TdeError):
    """An MCAP file that is not a readable tde recording; the message names the file."""


@dataclass
class Recording:
    """What :func:`read_recording` gives back: enough to redraw every figure."""

    grid: GridMap
    result: EpisodeResult
    summary: dict
    snapshots: list[int]
    eps: float
    uninformed_path: list[Cell] | None


def _mcap_reader():
    try:
        from mcap import reader
    except ImportError as e:  # pragma: no cover - the record extra is in the test extra
        raise UserError(_MISSING) from e
    return reader


def _fox():
    """The SDK's modules: ``foxglove``, ``foxglove.channels``, ``foxglove.messages``."""
    try:
        import foxglove
        from foxglove import channels, messages
    except ImportError as e:  # pragma: no cover - the record extra is in the test extra
        raise UserError(_MISSING) from e
    return foxglove, channels, messages


class _Out:
    """The SDK's MCAP writer on a Context of its own (not the SDK's global one, so two
    recordings in one process never share a channel): a typed channel per well-known
    topic, a JSON channel (JSON Schema) per tde topic, each message at an explicit log
    time."""

    def __init__(self, path: Path) -> None:
        self.fg, ch, self.m = _fox()
        self.typed = {"foxglove.Grid": ch.GridChannel, "foxglove.Log": ch.LogChannel,
                      "foxglove.SceneUpdate": ch.SceneUpdateChannel,
                      "foxglove.LocationFix": ch.LocationFixChannel}
        self.ctx = self.fg.Context()
        self.writer = self.fg.open_mcap(path, allow_overwrite=True, context=self.ctx)
        self.channels: dict = {}

    def put(self, topic: str, schema: str, t_ns: int, msg) -> None:
        if topic not in self.channels:
            kind = self.typed.get(schema)
            self.channels[topic] = (
                kind(topic, context=self.ctx) if kind is not None else
                self.fg.Channel(topic, schema={"title": schema, "type": "object"},
                                message_encoding="json", context=self.ctx))
        self.channels[topic].log(msg, log_time=t_ns)

    def close(self) -> None:
        self.writer.close()
        for c in self.channels.values():
            c.close()


def check_record_path(path: Path) -> None:
    """Before the run: the libraries are there (found, not imported: the SDK's native
    module waits for the end of the run) and ``path``'s folder can be made."""
    if any(importlib.util.find_spec(n) is None for n in ("foxglove", "mcap")):
        raise UserError(_MISSING)
    try:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"--record {path}: cannot create its folder: {e.strerror or e}") from None


def write_recording(path: Path, grid: GridMap, res: EpisodeResult, summary: dict, *,
                    snapshots: list[int], eps: float,
                    uninformed_path: list[Cell] | None = None) -> Path:
    """Write the episode ``res`` (run with ``record=True``) on ``grid`` to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    end = int(res.steps) * _NS
    out = _Out(path)
    m = out.m
    try:
        out.put("/tde/episode", "tde.Episode", 0,
                _episode_json(grid, res, snapshots, eps, uninformed_path))
        out.put("/map/true", "foxglove.Grid", 0, _grid_msg(m, grid.values, 0))
        out.put("/log", "foxglove.Log", 0,
                _log(m, 0, f"{res.method} episode on {grid.source}"))
        _put_rounds(out, grid, res)
        if res.estimate is not None:
            out.put("/map/estimate", "foxglove.Grid", end, _grid_msg(m, res.estimate, end))
            out.put("/map/uncertainty", "foxglove.Grid", end,
                    _grid_msg(m, res.uncertainty, end))
        reached = "reached the goal" if res.reached_goal else "did not reach the goal"
        out.put("/log", "foxglove.Log", end,
                _log(m, end, f"the Actor {reached}: cost {res.cost:g}, {res.steps} steps, "
                     f"{res.bits_total} bits"))
        out.put("/tde/summary", "tde.Summary", end, summary)
    finally:
        out.close()
    return path


def _put_rounds(out: _Out, grid: GridMap, res: EpisodeResult) -> None:
    geo, m = _geo(grid), out.m
    trails: dict[int, list[Cell]] = {}
    for rec in res.rounds:
        t_ns = int(rec.t) * _NS
        out.put("/tde/rounds", "tde.Round", t_ns, _round_json(rec))
        for sid, cell in rec.sensors.items():
            trails.setdefault(sid, []).append(cell)
        out.put("/scene", "foxglove.SceneUpdate", t_ns, _scene(m, res, rec, trails, t_ns))
        if geo is None:
            continue
        out.put("/actor/fix", "foxglove.LocationFix", t_ns, _fix(m, geo, rec.actor, t_ns))
        for sid, cell in sorted(rec.sensors.items()):
            out.put(f"/sensors/{sid}/fix", "foxglove.LocationFix", t_ns,
                    _fix(m, geo, cell, t_ns))


def _geo(grid: GridMap):
    from common.mavlink.geo import GeoError, GeoFrame

    try:
        return GeoFrame(map_shape=grid.shape)
    except GeoError:  # a map too large for the default cell size: no fixes
        return None


def _stamp(m, t_ns: int):
    return m.Timestamp(t_ns // _NS, t_ns % _NS)


def _pose(m, x: float = 0.0, y: float = 0.0):
    return m.Pose(position=m.Vector3(x=x, y=y, z=0.0),
                  orientation=m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))


def _fix(m, geo, cell: Cell, t_ns: int):
    lat, lon = geo.cell_to_latlon(tuple(cell))
    return m.LocationFix(timestamp=_stamp(m, t_ns), frame_id="map", latitude=lat,
                         longitude=lon, altitude=geo.home_alt_amsl_m,
                         position_covariance=[0.0] * 9,
                         position_covariance_type=m.LocationFixPositionCovarianceType.Unknown)


def _f8(values: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(values, dtype="<f8")


def _grid_msg(m, values: np.ndarray, t_ns: int):
    v = _f8(values)
    value = m.PackedElementField(name="value", offset=0,
                                 type=m.PackedElementFieldNumericType.Float64)
    return m.Grid(timestamp=_stamp(m, t_ns), frame_id="map", pose=_pose(m),
                  column_count=int(v.shape[1]), cell_size=m.Vector2(x=1.0, y=1.0),
                  row_stride=8 * int(v.shape[1]), cell_stride=8, fields=[value],
                  data=v.tobytes())


def _log(m, t_ns: int, message: str):
    return m.Log(timestamp=_stamp(m, t_ns), level=m.LogLevel.Info, message=message,
                 name="tde", file="", line=0)


def _entity(m, eid: str, cells, rgba, t_ns: int, width: float):
    """One line strip through the cells' centres and a sphere at the last one."""
    r, g, b, a = rgba
    xy = [(c[1] + 0.5, c[0] + 0.5) for c in cells]
    points = [m.Point3(x=x, y=y, z=0.0) for x, y in xy]
    line = m.LinePrimitive(type=m.LinePrimitiveLineType.LineStrip, pose=_pose(m),
                           thickness=width, scale_invariant=True, points=points,
                           color=m.Color(r=r, g=g, b=b, a=a))
    sphere = m.SpherePrimitive(pose=_pose(m, *(xy[-1] if xy else (0.0, 0.0))),
                               size=m.Vector3(x=1.0, y=1.0, z=1.0),
                               color=m.Color(r=r, g=g, b=b, a=a))
    return m.SceneEntity(timestamp=_stamp(m, t_ns), frame_id="map", id=eid,
                         lifetime=m.Duration(0, 0), frame_locked=False, lines=[line],
                         spheres=[sphere])


def _scene(m, res: EpisodeResult, rec: RoundRecord, trails: dict[int, list[Cell]],
           t_ns: int):
    route = res.actor_path[: int(rec.t) + 1]
    entities = [_entity(m, "actor_route", route, _BLUE, t_ns, 3.0),
                _entity(m, "actor_plan", rec.path, _GREEN, t_ns, 2.0)]
    for k, (sid, trail) in enumerate(sorted(trails.items())):
        entities.append(_entity(m, f"sensor_{sid}", trail, (*_SENSOR_RGB[k % 4], 1.0), t_ns,
                                1.5))
    return m.SceneUpdate(deletions=[], entities=entities)


def _round_json(rec: RoundRecord) -> dict:
    return {"t": int(rec.t), "actor": list(rec.actor), "path": [list(c) for c in rec.path],
            "sensors": {str(k): list(v) for k, v in sorted(rec.sensors.items())}}


def _map_json(values: np.ndarray | None) -> str | None:
    """A map as base64 of its little-endian float64 cells, row by row (exact)."""
    return None if values is None else base64.b64encode(_f8(values).tobytes()).decode()


def _episode_json(grid: GridMap, res: EpisodeResult, snapshots: list[int], eps: float,
                  uninformed_path: list[Cell] | None) -> dict:
    cells = _cells_json
    return {
        "map_source": grid.source, "map_shape": list(grid.shape), "eps": eps,
        "snapshots": [int(t) for t in snapshots], "method": res.method,
        "goal": list(res.goal), "reached_goal": bool(res.reached_goal),
        "cost": float(res.cost), "steps": int(res.steps), "actor_path": cells(res.actor_path),
        "bits_per_sensor": {str(k): int(v) for k, v in res.bits_per_sensor.items()},
        "sensor_trajectories": {str(k): cells(v) for k, v in res.sensor_trajectories.items()},
        "sensor_starts": {str(k): list(v) for k, v in res.sensor_starts.items()},
        "thetas": {str(k): [int(x) for x in v] for k, v in res.thetas.items()},
        "uplink_bytes": int(res.uplink_bytes), "downlink_bytes": int(res.downlink_bytes),
        "rejected": int(res.rejected),
        "diagnosis": [asdict(d) for d in res.diagnosis],
        "misled_cells": _flat(res.misled_cells), "hidden_cells": _flat(res.hidden_cells),
        "uninformed_path": None if uninformed_path is None else cells(uninformed_path),
        "maps": {"true": _map_json(grid.values), "estimate": _map_json(res.estimate),
                 "uncertainty": _map_json(res.uncertainty)},
    }


def _cells_json(cells) -> list[list[int]]:
    return [[int(c[0]), int(c[1])] for c in cells]


def _flat(a: np.ndarray | None) -> list[int] | None:
    return None if a is None else [int(x) for x in a]


def read_recording(path: Path) -> Recording:
    """Read a recording back; :class:`RecordingError` (naming ``path``) on any file that
    is not a complete tde recording: truncated, garbage, or missing a channel."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            msgs = _read_messages(f)
        return _rebuild(msgs)
    except OSError as e:
        raise RecordingError(f"{path}: cannot read: {e.strerror or e}") from None
    except TdeError as e:
        raise RecordingError(f"{path}: not a tde recording: {e}") from None
    except Exception as e:  # untrusted bytes: mcap's and json's errors alike, typed here
        raise RecordingError(f"{path}: not a readable tde recording "
                             f"({type(e).__name__}: {e})") from None


def _read_messages(f) -> dict[str, list[dict]]:
    """tde's own JSON channels; the Foxglove messages are for Foxglove (not decoded)."""
    reader = _mcap_reader().make_reader(f)
    topics = ("/tde/episode", "/tde/rounds", "/tde/summary")
    msgs: dict[str, list[dict]] = {t: [] for t in topics}
    for _schema, channel, message in reader.iter_messages(topics=list(topics),
                                                          log_time_order=False):
        if channel.message_encoding != "json":
            raise RecordingError(f"{channel.topic} is {channel.message_encoding!r}, not json")
        msgs[channel.topic].append(json.loads(message.data))
    for t in ("/tde/episode", "/tde/summary"):
        if len(msgs[t]) != 1:
            raise RecordingError(f"expected one {t} message, found {len(msgs[t])}")
    return msgs


def _map_values(text: str, shape) -> np.ndarray:
    raw = base64.b64decode(text, validate=True)
    rows, cols = (int(n) for n in shape)
    if len(raw) != 8 * rows * cols:
        raise RecordingError(f"a map of {len(raw)} bytes is not {rows} x {cols} float64")
    return np.frombuffer(raw, dtype="<f8").reshape(rows, cols).copy()


def _rebuild(msgs: dict[str, list[dict]]) -> Recording:
    e = msgs["/tde/episode"][0]
    maps = e["maps"]
    grid = GridMap(_map_values(maps["true"], e["map_shape"]), source=str(e["map_source"]))

    def cells(v) -> list[Cell]:
        return [(int(c[0]), int(c[1])) for c in v]

    def keyed(d: dict, f) -> dict:
        return {int(k): f(v) for k, v in d.items()}

    rounds = [RoundRecord(t=int(r["t"]), actor=tuple(cells([r["actor"]])[0]),
                          path=tuple(cells(r["path"])), sensors=keyed(r["sensors"], tuple))
              for r in msgs["/tde/rounds"]]
    est = [_map_values(maps[k], e["map_shape"]) for k in ("estimate", "uncertainty")
           if maps[k] is not None]
    flat = {k: None if e[k] is None else np.array(e[k], dtype=np.int64)
            for k in ("misled_cells", "hidden_cells")}
    res = EpisodeResult(
        method=str(e["method"]), goal=tuple(cells([e["goal"]])[0]),
        reached_goal=bool(e["reached_goal"]), cost=float(e["cost"]), steps=int(e["steps"]),
        actor_path=cells(e["actor_path"]), bits_per_sensor=keyed(e["bits_per_sensor"], int),
        sensor_trajectories=keyed(e["sensor_trajectories"], cells),
        sensor_starts=keyed(e["sensor_starts"], tuple),
        thetas=keyed(e["thetas"], lambda v: [int(x) for x in v]),
        uplink_bytes=int(e["uplink_bytes"]), downlink_bytes=int(e["downlink_bytes"]),
        rejected=int(e["rejected"]), rounds=sorted(rounds, key=lambda r: r.t),
        estimate=est[0] if len(est) == 2 else None,
        uncertainty=est[1] if len(est) == 2 else None,
        diagnosis=[RoundDiagnosis(**d) for d in e["diagnosis"]], **flat)
    up = e["uninformed_path"]
    return Recording(grid=grid, result=res, summary=msgs["/tde/summary"][0],
                     snapshots=[int(t) for t in e["snapshots"]], eps=float(e["eps"]),
                     uninformed_path=None if up is None else cells(up))

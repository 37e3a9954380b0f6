"""JSON Schemas of the Foxglove well-known messages a recording uses (:mod:`actor.recording`).

Foxglove picks its panels by the schema *name* (``foxglove.Grid``, ...); the messages are
JSON (``message_encoding`` ``json``), bytes fields base64, as Foxglove reads them. Only the
fields tde writes are listed; each schema is the subset of Foxglove's published one.
"""

from __future__ import annotations

import json

_TIME = {"type": "object", "properties": {"sec": {"type": "integer"},
                                          "nsec": {"type": "integer"}}}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}
_COLOR = {"type": "object", "properties": {k: {"type": "number"} for k in "rgba"}}

GRID = {
    "title": "foxglove.Grid", "type": "object",
    "properties": {
        "timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE,
        "column_count": {"type": "integer"},
        "cell_size": {"type": "object", "properties": {"x": {"type": "number"},
                                                       "y": {"type": "number"}}},
        "row_stride": {"type": "integer"}, "cell_stride": {"type": "integer"},
        "fields": {"type": "array", "items": {"type": "object", "properties": {
            "name": {"type": "string"}, "offset": {"type": "integer"},
            "type": {"type": "integer"}}}},
        "data": {"type": "string", "contentEncoding": "base64"},
    },
}

_LINE = {"type": "object", "properties": {
    "type": {"type": "integer"}, "pose": _POSE, "thickness": {"type": "number"},
    "scale_invariant": {"type": "boolean"}, "points": {"type": "array", "items": _VEC3},
    "color": _COLOR}}
_SPHERE = {"type": "object", "properties": {"pose": _POSE, "size": _VEC3, "color": _COLOR}}

SCENE_UPDATE = {
    "title": "foxglove.SceneUpdate", "type": "object",
    "properties": {
        "deletions": {"type": "array"},
        "entities": {"type": "array", "items": {"type": "object", "properties": {
            "timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"},
            "lifetime": _TIME, "frame_locked": {"type": "boolean"},
            "lines": {"type": "array", "items": _LINE},
            "spheres": {"type": "array", "items": _SPHERE}}}},
    },
}

LOCATION_FIX = {
    "title": "foxglove.LocationFix", "type": "object",
    "properties": {
        "timestamp": _TIME, "frame_id": {"type": "string"},
        "latitude": {"type": "number"}, "longitude": {"type": "number"},
        "altitude": {"type": "number"},
        "position_covariance": {"type": "array", "items": {"type": "number"}},
        "position_covariance_type": {"type": "integer"},
    },
}

LOG = {
    "title": "foxglove.Log", "type": "object",
    "properties": {
        "timestamp": _TIME, "level": {"type": "integer"}, "message": {"type": "string"},
        "name": {"type": "string"}, "file": {"type": "string"}, "line": {"type": "integer"},
    },
}

#: foxglove.NumericType FLOAT64; foxglove.Log level INFO; LinePrimitive LINE_STRIP.
FLOAT64 = 8
LOG_INFO = 2
LINE_STRIP = 0

#: schema name -> JSON Schema; the ``tde.*`` ones are tde's own JSON objects.
SCHEMAS: dict[str, dict] = {
    "foxglove.Grid": GRID, "foxglove.SceneUpdate": SCENE_UPDATE,
    "foxglove.LocationFix": LOCATION_FIX, "foxglove.Log": LOG,
    "tde.Summary": {"title": "tde.Summary", "type": "object"},
    "tde.Round": {"title": "tde.Round", "type": "object"},
    "tde.Episode": {"title": "tde.Episode", "type": "object"},
}


def schema_bytes(name: str) -> bytes:
    return json.dumps(SCHEMAS[name]).encode()


def stamp(t_ns: int) -> dict:
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}

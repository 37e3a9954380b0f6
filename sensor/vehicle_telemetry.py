"""The Sensor's reading of its vehicle's telemetry: pure functions over :class:`VehicleTelemetry`.

:func:`absorb_telemetry` folds one LOCAL_POSITION_NED, GLOBAL_POSITION_INT or HEARTBEAT
into the latest telemetry; :func:`latest_ned` is where the vehicle is (LOCAL_POSITION_NED,
else GLOBAL_POSITION_INT through the :class:`~common.mavlink.geo.GeoFrame`), and
:func:`settled` whether it has arrived; :class:`StatusTextAssembler` puts chunked
STATUSTEXTs back together. No I/O and no clock: the caller passes the wall
time a message arrived. Units: NED metres, m/s, vehicle milliseconds (``time_boot_ms``).
:class:`sensor.vehicle_link.VehicleLink` receives the messages and does the waiting.
"""

from __future__ import annotations

import math
from typing import Any

from common.grid import Cell
from common.mavlink import ml
from common.mavlink.geo import GeoFrame
from sensor.vehicle_results import VehicleTelemetry

#: Speed (m/s) below which the vehicle counts as at rest.
AT_REST_MPS = 0.1

Target = tuple[float | None, float | None, float]

#: ``time_boot_ms`` is a uint32: it wraps every 2^32 ms (49.7 days of vehicle time).
TIME_BOOT_WRAP_MS = 2**32


def unwrap_time_boot_ms(latest_ms: int, raw_ms: int) -> int:
    """``raw_ms`` (a uint32 ``time_boot_ms``) as milliseconds that never wrap: the value
    congruent to it modulo 2^32 nearest ``latest_ms`` (the unwrapped time heard last;
    negative: nothing heard yet, ``raw_ms`` as it is)."""
    if latest_ms < 0:
        return raw_ms
    t = latest_ms - latest_ms % TIME_BOOT_WRAP_MS + raw_ms
    if t < latest_ms - TIME_BOOT_WRAP_MS // 2:
        t += TIME_BOOT_WRAP_MS
    elif t > latest_ms + TIME_BOOT_WRAP_MS // 2:
        t -= TIME_BOOT_WRAP_MS
    return t


def absorb_telemetry(t: VehicleTelemetry, msg: Any, wall_s: float) -> bool:
    """Update ``t`` from one position or HEARTBEAT message received at monotonic ``wall_s``.

    GLOBAL_POSITION_INT's 1e-7 degrees and millimetres become degrees and metres;
    ``time_boot_ms`` never goes back and is unwrapped past 2^32 ms
    (:func:`unwrap_time_boot_ms`). False (``t`` untouched) for any other message."""
    mtype = msg.get_type()
    if mtype == "LOCAL_POSITION_NED":
        t.ned, t.velocity = (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz)
        t.time_boot_ms = max(t.time_boot_ms, unwrap_time_boot_ms(t.time_boot_ms,
                                                                  msg.time_boot_ms))
        t.position_samples += 1
        t.last_position_wall = wall_s
    elif mtype == "GLOBAL_POSITION_INT":
        t.lat_lon, t.relative_alt_m = (msg.lat * 1e-7, msg.lon * 1e-7), msg.relative_alt / 1e3
        t.time_boot_ms = max(t.time_boot_ms, unwrap_time_boot_ms(t.time_boot_ms,
                                                                  msg.time_boot_ms))
        t.last_position_wall = wall_s
    elif mtype == "HEARTBEAT":
        t.mode, t.system_status = msg.custom_mode, msg.system_status
        t.armed = bool(msg.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED)
    else:
        return False
    return True


class StatusTextAssembler:
    """Reassembles MAVLink 2 chunked STATUSTEXTs (``id`` != 0, ``chunk_seq`` from 0; every
    chunk but the last is 50 characters). A chunk the sender padded with spaces to end at
    a word boundary gets one space back instead of the padding; a missing chunk becomes
    " ... ". At most ``keep`` texts are pending at once (the oldest is dropped)."""

    def __init__(self, keep: int = 8) -> None:
        self.keep = keep
        self._pending: dict[int, dict[int, str]] = {}

    def add(self, msg: Any) -> str | None:
        """The whole text once ``msg`` (a STATUSTEXT) completes one, else None."""
        seq = getattr(msg, "chunk_seq", None)
        text_id = msg.id if seq is not None else 0  # without the extension: one chunk
        if text_id == 0:
            return str(msg.text)
        chunks = self._pending.pop(text_id, {})
        chunks[seq] = msg.text
        if len(msg.text) >= 50:
            self._pending[text_id] = chunks
            while len(self._pending) > self.keep:
                del self._pending[next(iter(self._pending))]
            return None
        parts = [chunks.get(i) for i in range(seq + 1)]
        return "".join(" ... " if p is None else p if i == seq or not p.endswith(" ")
                       else p.rstrip(" ") + " " for i, p in enumerate(parts))


def latest_ned(t: VehicleTelemetry, geo: GeoFrame) -> tuple[float, float, float] | None:
    """The latest position (NED, m): LOCAL_POSITION_NED, else GLOBAL_POSITION_INT; None yet."""
    if t.ned is not None:
        return t.ned
    if t.lat_lon is not None and t.relative_alt_m is not None:
        n, e = geo.latlon_to_ned(*t.lat_lon)
        return n, e, -t.relative_alt_m
    return None


def latest_cell(t: VehicleTelemetry, geo: GeoFrame) -> Cell | None:
    """The cell of :func:`latest_ned` (None without any position yet)."""
    ned = latest_ned(t, geo)
    return None if ned is None else geo.ned_to_cell(ned[0], ned[1])


def settled(t: VehicleTelemetry, target: Target, after: int, tol_m: float) -> bool:
    """A LOCAL_POSITION_NED newer than sample number ``after`` is within ``tol_m`` metres of
    ``target`` (a None north/east: any horizontal position) and the vehicle nearly at rest."""
    if t.ned is None or t.position_samples <= after:
        return False
    if math.sqrt(sum(v * v for v in t.velocity)) > AT_REST_MPS:
        return False
    if abs(t.ned[2] - target[2]) > tol_m:
        return False
    if target[0] is None or target[1] is None:
        return True
    return math.hypot(t.ned[0] - target[0], t.ned[1] - target[1]) <= tol_m

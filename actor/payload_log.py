"""The Actor's append-only payload log: what it accepted, per round, on disk (crash recovery).

The magic ``b"TDEPLOG1"``, then records framed as u32 length + u32 CRC32(body) + a msgpack
body, big-endian: ``["mission", digest]`` first, then per round ``["begin", ...]``, its
``["payload", ...]`` records and ``["end", ...]``. What each holds and when it is fsync'd:
``docs/faults.md``, "The Actor's payload log". A torn or garbled tail is skipped on reading
(``skipped_bytes``) and cut off when the log is reopened for appending. Pure file I/O: no
transport, no node logic. Errors are :class:`PayloadLogError`.
"""

from __future__ import annotations

import hashlib
import logging
import os
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgpack

from common.errors import TdeError

log = logging.getLogger("tde.actor.log")

MAGIC = b"TDEPLOG1"
_FRAME = struct.Struct(">II")
MAX_RECORD = 1 << 20  # bytes; a length above this is garbage, not a record


class PayloadLogError(TdeError, ValueError):
    """The payload log cannot be used (not a log, another mission, unwritable)."""


@dataclass(frozen=True)
class LogRecord:
    """One decoded record (fields not used by its kind are left at their defaults)."""

    kind: str  # "begin" | "payload" | "end"
    t: int
    active: tuple[int, ...] = ()
    key: str = ""
    payload: bytes = b""
    position: tuple[int, int] | None = None
    counts: dict[str, int] | None = None  # "end" only: rejection counters, wire totals


@dataclass(frozen=True)
class LogContents:
    """Everything valid in a log, and how many trailing bytes were skipped as torn/garbled."""

    digest: str | None
    records: tuple[LogRecord, ...]
    valid_bytes: int
    skipped_bytes: int


def mission_digest(*parts: Any) -> str:
    """A short fingerprint of whatever identifies a mission (its repr, hashed)."""
    return hashlib.sha256(repr(parts).encode()).hexdigest()[:16]


def frame(body: list[Any]) -> bytes:
    """Length + CRC32 framing of one record body."""
    data = msgpack.packb(body, use_bin_type=True)
    return _FRAME.pack(len(data), zlib.crc32(data)) + data


def _record(body: Any) -> LogRecord | str | None:
    """A decoded record, the digest string of a mission record, or None if malformed."""
    if not isinstance(body, list) or not body or not isinstance(body[0], str):
        return None
    kind, rest = body[0], body[1:]
    try:
        if kind == "mission" and len(rest) == 1 and isinstance(rest[0], str):
            return rest[0]
        if kind == "begin" and len(rest) == 2:
            return LogRecord("begin", int(rest[0]), active=tuple(int(s) for s in rest[1]))
        if kind == "payload" and len(rest) == 3 and isinstance(rest[2], bytes):
            return LogRecord("payload", int(rest[0]), key=str(rest[1]), payload=rest[2])
        if kind == "end" and len(rest) in (2, 3) and len(rest[1]) == 2:
            counts = _counts(rest[2]) if len(rest) == 3 else None
            if len(rest) == 3 and counts is None:
                return None
            return LogRecord("end", int(rest[0]), position=(int(rest[1][0]), int(rest[1][1])),
                             counts=counts)
    except (TypeError, ValueError, OverflowError, KeyError, IndexError):  # int(inf), {}[0]
        return None
    return None


def _counts(raw: Any) -> dict[str, int] | None:
    """A ``{name: count}`` map of str to non-negative int, or None if it is not one."""
    if not isinstance(raw, dict):
        return None
    ok = all(isinstance(k, str) and isinstance(v, int) and not isinstance(v, bool) and v >= 0
             for k, v in raw.items())
    return dict(raw) if ok else None


def parse_log(data: bytes, source: str = "<bytes>") -> LogContents:
    """Decode a whole log image; stops at the first torn or garbled record."""
    if not data.startswith(MAGIC):
        raise PayloadLogError(f"{source}: not a tde payload log (bad magic {data[:8]!r})")
    pos, digest, records = len(MAGIC), None, []
    while pos < len(data):
        rec = _next(data, pos)
        if rec is None:
            break
        item, end = rec
        if isinstance(item, str):
            if digest is not None:
                break  # a second mission record: garbage
            digest = item
        else:
            records.append(item)
        pos = end
    skipped = len(data) - pos
    if skipped:
        log.warning("%s: torn or garbled tail skipped (%d bytes after byte %d)",
                    source, skipped, pos)
    return LogContents(digest, tuple(records), pos, skipped)


def _next(data: bytes, pos: int) -> tuple[LogRecord | str, int] | None:
    if pos + _FRAME.size > len(data):
        return None
    length, crc = _FRAME.unpack_from(data, pos)
    start, end = pos + _FRAME.size, pos + _FRAME.size + length
    if length > MAX_RECORD or end > len(data):
        return None
    body = data[start:end]
    if zlib.crc32(body) != crc:
        return None
    try:
        item = _record(msgpack.unpackb(body, raw=False, strict_map_key=True))
    except (ValueError, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError):
        return None
    return (item, end) if item is not None else None


def read_log(path: str | Path) -> LogContents:
    """Read a log file (typed error if it is unreadable or not a log)."""
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise PayloadLogError(f"{path}: cannot read the payload log: {e}") from e
    return parse_log(data, str(path))


class PayloadLog:
    """An open log, appending. Use :meth:`open`; every method may raise PayloadLogError."""

    def __init__(self, fd: int, path: Path, fsync: Callable[[int], None]) -> None:
        self._fd, self.path, self._fsync = fd, path, fsync
        self.fsyncs = 0

    @classmethod
    def open(cls, path: str | Path, digest: str, *,
             fsync: Callable[[int], None] = os.fsync) -> tuple[PayloadLog, LogContents]:
        """Open (creating it if absent) and return the log with what it already holds.

        An existing log's torn tail is cut off; a log of another mission (``digest``
        differs) is refused.
        """
        path = Path(path)
        contents = read_log(path) if path.exists() and path.stat().st_size else None
        if contents is not None and contents.digest not in (None, digest):
            raise PayloadLogError(f"{path}: the payload log is of another mission "
                                  f"(digest {contents.digest}, this mission {digest})")
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as e:
            raise PayloadLogError(f"{path}: cannot open the payload log: {e}") from e
        plog = cls(fd, path, fsync)
        if contents is None:
            os.ftruncate(fd, 0)
            plog._write(MAGIC + frame(["mission", digest]), sync=True)
            contents = LogContents(digest, (), len(MAGIC), 0)
        else:
            os.ftruncate(fd, contents.valid_bytes)
            if contents.digest is None:
                plog._write(frame(["mission", digest]), sync=True, at=contents.valid_bytes)
        os.lseek(fd, 0, os.SEEK_END)
        return plog, contents

    def _write(self, data: bytes, *, sync: bool, at: int | None = None) -> None:
        try:
            if at is not None:
                os.lseek(self._fd, at, os.SEEK_SET)
            view = memoryview(data)
            while view:
                view = view[os.write(self._fd, view):]
            if sync:
                self._fsync(self._fd)
                self.fsyncs += 1
        except OSError as e:
            raise PayloadLogError(f"{self.path}: cannot write the payload log: {e}") from e

    def begin_round(self, t: int, active: list[int], *, sync: bool = True) -> None:
        """Round ``t`` starts with ``active`` (fsync'd: call before publishing the plan)."""
        self._write(frame(["begin", t, list(active)]), sync=sync)

    def payload(self, t: int, key: str, data: bytes) -> None:
        """One accepted payload of round ``t`` (written now, fsync'd at the round's end)."""
        self._write(frame(["payload", t, key, bytes(data)]), sync=False)

    def end_round(self, t: int, position: tuple[int, int],
                  counts: dict[str, int] | None = None) -> None:
        """Round ``t`` closed, the Actor now at ``position`` (fsync'd). ``counts``: what was
        not accepted so far and the uplink's totals, so a restarted Actor carries them on."""
        body: list[Any] = ["end", t, [int(position[0]), int(position[1])]]
        if counts is not None:
            body.append({str(k): int(v) for k, v in counts.items()})
        self._write(frame(body), sync=True)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


@dataclass(frozen=True)
class LoggedRound:
    """One round as the log has it; ``position`` is None if the round never closed."""

    t: int
    active: tuple[int, ...]
    payloads: tuple[tuple[str, bytes], ...]
    position: tuple[int, int] | None
    counts: dict[str, int] | None = None


def logged_rounds(contents: LogContents) -> list[LoggedRound]:
    """Group records into rounds; the last may be open (begun, not ended).

    Raises PayloadLogError if the records are out of order (a log not written by tde).
    """
    out: list[LoggedRound] = []
    cur: dict[str, Any] | None = None
    for rec in contents.records:
        if rec.kind == "begin":
            expected = out[-1].t + 1 if out else 0
            if cur is not None or rec.t != expected:
                raise PayloadLogError(f"payload log: round {rec.t} begins out of order")
            cur = {"t": rec.t, "active": rec.active, "payloads": []}
        elif cur is None or rec.t != cur["t"]:
            raise PayloadLogError(f"payload log: {rec.kind} record of round {rec.t} outside it")
        elif rec.kind == "payload":
            cur["payloads"].append((rec.key, rec.payload))
        else:
            out.append(LoggedRound(cur["t"], cur["active"], tuple(cur["payloads"]), rec.position,
                                   rec.counts))
            cur = None
    if cur is not None:
        out.append(LoggedRound(cur["t"], cur["active"], tuple(cur["payloads"]), None))
    return out

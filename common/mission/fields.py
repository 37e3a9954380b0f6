"""Strict readers of mission TOML tables: every fault names the file and the field."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from common.errors import is_int
from common.grid import Cell
from common.params import ConfigError


class MissionError(ConfigError):
    """The mission file (or an override) is invalid; the message names the file and field."""


def table_of(data: Mapping[str, Any], name: str, source: str) -> Mapping[str, Any]:
    """The ``[name]`` table of ``data`` (empty if absent; MissionError if not a table)."""
    t = data.get(name, {})
    if not isinstance(t, dict):
        raise MissionError(f"{source}: [{name}] must be a table")
    return t


def check_keys(t: Mapping[str, Any], known: set[str], source: str, where: str) -> None:
    """MissionError naming the first field of ``t`` that is not in ``known``."""
    unknown = sorted(set(t) - known)
    if unknown:
        raise MissionError(
            f"{source}: {where}: unknown field {unknown[0]!r} (known: {', '.join(sorted(known))})"
        )


@dataclass(frozen=True)
class FieldReader:
    """Typed reads of one table; every error names the file, the table and the field."""

    source: str
    where: str
    t: Mapping[str, Any]

    def fail(self, key: str, what: str) -> MissionError:
        """The MissionError for field ``key``: it ``what`` (e.g. "must be true or false")."""
        return MissionError(
            f"{self.source}: {self.where} field {key!r} {what}, got {self.t[key]!r}"
        )

    def integer(
        self, key: str, default: int | None, *, lo: int | None = None, hi: int | None = None
    ) -> int | None:
        if key not in self.t:
            return default
        v = self.t[key]
        if not is_int(v) or (lo is not None and v < lo) or (hi is not None and v > hi):
            rng = f" in {lo}..{hi}" if hi is not None else (f" >= {lo}" if lo is not None else "")
            raise self.fail(key, f"must be an integer{rng}")
        return int(v)

    def number(self, key: str, default: float | None, *, positive: bool) -> float | None:
        if key not in self.t:
            return default
        v = self.t[key]
        ok = (is_int(v) or isinstance(v, float)) and math.isfinite(v)
        if not ok or (positive and v <= 0) or (not positive and v < 0):
            raise self.fail(
                key, "must be a " + ("positive" if positive else "non-negative") + " number"
            )
        return float(v)

    def boolean(self, key: str, default: bool) -> bool:
        if key not in self.t:
            return default
        if not isinstance(self.t[key], bool):
            raise self.fail(key, "must be true or false")
        return bool(self.t[key])

    def string(self, key: str, default: str) -> str:
        if key not in self.t:
            return default
        if not isinstance(self.t[key], str) or not self.t[key]:
            raise self.fail(key, "must be a non-empty string")
        return str(self.t[key])

    def choice(self, key: str, options: tuple[str, ...], default: str) -> str:
        v = self.string(key, default)
        if v not in options:
            raise self.fail(key, f"must be one of {', '.join(options)}")
        return v

    def size(self, key: str) -> tuple[int, int] | None:
        if key not in self.t:
            return None
        v = self.t[key]
        dims = [v] if is_int(v) else v
        if (
            not isinstance(dims, list)
            or len(dims) not in (1, 2)
            or not all(is_int(d) and d >= 1 for d in dims)
        ):
            raise self.fail(key, "must be a positive integer H or [H, W]")
        return (int(dims[0]), int(dims[-1]))

    def cell(self, key: str) -> Cell | None:
        if key not in self.t:
            return None
        v = self.t[key]
        if not isinstance(v, list) or len(v) != 2 or not all(is_int(x) and x >= 0 for x in v):
            raise self.fail(key, "must be [row, col], two non-negative integers")
        return (int(v[0]), int(v[1]))

    def endpoints(self, key: str, default: tuple[str, ...]) -> tuple[str, ...]:
        if key not in self.t:
            return default
        v = self.t[key]
        if not isinstance(v, list) or not all(isinstance(e, str) and "/" in e for e in v):
            raise self.fail(key, 'must be a list of zenoh endpoints like "tcp/HOST:PORT"')
        return tuple(v)


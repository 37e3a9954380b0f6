"""A parsed mission (plain TOML data) written back as TOML text, for the processes of
``tde launch`` to read: tables, arrays of tables, inline tables and the scalar types
``tomllib`` returns (dates excepted). ``tomllib.loads(toml_text(d)) == d``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any

from common.mission.fields import MissionError


def toml_text(data: Mapping[str, Any]) -> str:
    """``data`` as a TOML document: scalars first, then ``[table]``s and ``[[array]]``s."""
    lines = [f"{_key(k)} = {_value(v)}" for k, v in data.items() if not _is_table(v)
             and not _is_table_array(v)]
    for k, v in data.items():
        if _is_table(v):
            lines += ["", f"[{_key(k)}]", *(f"{_key(a)} = {_value(b)}" for a, b in v.items())]
        elif _is_table_array(v):
            for item in v:
                lines += ["", f"[[{_key(k)}]]",
                          *(f"{_key(a)} = {_value(b)}" for a, b in item.items())]
    return "\n".join(lines).lstrip("\n") + "\n"


def _is_table(v: Any) -> bool:
    return isinstance(v, Mapping)


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, Mapping) for x in v)


def _key(k: str) -> str:
    bare = k and all(c.isascii() and (c.isalnum() or c in "-_") for c in k)
    return k if bare else json.dumps(k, ensure_ascii=False)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        return ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):  # a JSON string is a TOML basic string (no \u surrogates here)
        return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{_key(a)} = {_value(b)}" for a, b in v.items()) + "}"
    raise MissionError(f"cannot write {type(v).__name__} {v!r} to a mission file")

"""Reading a TOML file given by the user, every failure as the caller's typed error.

One place for what the mission, parameter, codebook and vehicle files share: a
missing file, a directory, unreadable bytes and invalid TOML each give one line
naming the file (``error`` is the caller's :class:`common.errors.TdeError` subclass).
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from common.errors import TdeError


def read_toml(path: str | Path, error: type[TdeError], *, what: str = "file") -> dict[str, Any]:
    """The parsed TOML document at ``path``; ``what`` names the file in messages."""
    p = Path(path)
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise error(f"{p}: no such {what}") from None
    except IsADirectoryError:
        raise error(f"{p}: is a directory, not a {what}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise error(f"{p}: not valid TOML: {e}") from None
    except RecursionError:  # tomllib recurses once per nested array or inline table
        raise error(f"{p}: not valid TOML here: arrays or tables nested too deeply") from None
    except OSError as e:
        raise error(f"{p}: cannot read: {e}") from None


def toml_value(text: str) -> Any:
    """``text`` read as one TOML value (``--set KEY=VALUE``), or the text itself when it is
    not one (too deep a nesting included): the field's own check then refuses it."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except (tomllib.TOMLDecodeError, RecursionError):
        return text

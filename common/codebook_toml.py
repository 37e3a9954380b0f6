"""Custom codebooks from TOML files (format: :func:`load_codebook`).

Every fault raises :class:`common.codebook.CodebookError` naming the file,
the template and what is wrong.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from common.codebook import (
    SYMBOLS,
    Codebook,
    CodebookError,
    Template,
    template_from_cells,
    template_from_grid,
)
from common.tomlfile import read_toml

_TEMPLATE_KEYS = {"name", "grid", "height", "width", "groups"}


def load_codebook(path: str | Path) -> Codebook:
    """Read a codebook from a TOML file; CodebookError names the file, template and fault.

    An optional top-level ``window = [h, w]`` and one ``[[template]]`` table per
    template, in theta order (the first is theta = 1). Each has a ``name`` and
    either a picture (``grid``, read by :func:`template_from_grid`) or explicit groups::

        [[template]]
        name = "rows"
        grid = \"\"\"
        AAAAAAA
        ...
        \"\"\"

        [[template]]
        name = "two cells"
        height = 7
        width = 7
        groups = [[[0, 0], [0, 1]], [[3, 3]]]   # per compressed cell: [row, col] members

    Window sides must be odd (the window is centred on the sender), every template of a
    codebook has the same window, and names are unique.
    """
    path = Path(path)
    data = read_toml(path, CodebookError)
    return codebook_from_mapping(data, source=str(path))


def codebook_from_mapping(data: Mapping[str, Any], *, source: str = "<mapping>") -> Codebook:
    """Build a codebook from parsed TOML; errors name ``source``, the template and the fault."""
    unknown = sorted(set(data) - {"window", "template"})
    if unknown:
        raise CodebookError(f"{source}: unknown top-level keys {unknown} (known: template, window)")
    window = _window_field(source, data.get("window"))
    entries = data.get("template", [])
    if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
        raise CodebookError(f"{source}: 'template' must be an array of tables ([[template]])")
    if not entries:
        raise CodebookError(f"{source}: no templates (add [[template]] tables)")
    templates: list[Template] = []
    for n, entry in enumerate(entries, start=1):
        try:
            t = _template_entry(entry, window)
            if window is not None and t.window != window:
                raise CodebookError(
                    f"template {t.name!r}: {t.height}x{t.width} window, but the codebook window"
                    f" is {window[0]}x{window[1]}: mixed window sizes"
                )
        except CodebookError as e:
            raise CodebookError(f"{source}: [[template]] #{n} (theta={n}): {e}") from None
        templates.append(t)
        window = window or t.window
    return Codebook(tuple(templates), source=source)


def _window_field(source: str, value: Any) -> tuple[int, int] | None:
    if value is None:
        return None
    if (
        not isinstance(value, list)
        or len(value) != 2
        or not all(isinstance(v, int) and not isinstance(v, bool) for v in value)
    ):
        raise CodebookError(f"{source}: 'window' must be [height, width] integers, got {value!r}")
    return value[0], value[1]


def _template_entry(entry: Mapping[str, Any], window: tuple[int, int] | None) -> Template:
    """One [[template]] table; ``window`` is the size a 'groups' entry without one gets."""
    name = entry.get("name")
    if not isinstance(name, str) or not name:
        raise CodebookError("every template needs a non-empty string 'name'")
    where = f"template {name!r}"
    unknown = sorted(set(entry) - _TEMPLATE_KEYS)
    if unknown:
        raise CodebookError(f"{where}: unknown keys {unknown} (known: {sorted(_TEMPLATE_KEYS)})")
    if ("grid" in entry) == ("groups" in entry):
        raise CodebookError(f"{where}: give exactly one of 'grid' or 'groups'")
    size = _declared_size(where, entry)
    if "grid" in entry:
        return template_from_grid(name, entry["grid"], window=size)
    size = size or window
    if size is None:
        raise CodebookError(f"{where}: 'groups' needs 'height' and 'width' (or a top 'window')")
    return template_from_cells(name, size[0], size[1], entry["groups"])


def _declared_size(where: str, entry: Mapping[str, Any]) -> tuple[int, int] | None:
    """The entry's own ``(height, width)``, None when it gives neither."""
    if ("height" in entry) != ("width" in entry):
        raise CodebookError(f"{where}: give both 'height' and 'width' or neither")
    if "height" not in entry:
        return None
    h, w = entry["height"], entry["width"]
    for side, v in (("height", h), ("width", w)):
        if not isinstance(v, int) or isinstance(v, bool):
            raise CodebookError(f"{where}: {side} must be an integer, got {v!r}")
    return h, w


def codebook_to_toml(codebook: Codebook) -> str:
    """TOML text for ``codebook`` that :func:`load_codebook` reads back to an equal codebook."""
    h, w = codebook.window
    out = [f"window = [{h}, {w}]"]
    for t in codebook.templates:
        out += ["", "[[template]]", f"name = {_toml_string(t.name)}"]
        if t.k <= len(SYMBOLS):
            out.append(f'grid = """\n{t.picture()}\n"""')
        else:
            groups = ", ".join(
                "[" + ", ".join(f"[{q // w}, {q % w}]" for q in g) + "]" for g in t.groups
            )
            out.append(f"groups = [{groups}]")
    return "\n".join(out) + "\n"


def _toml_string(s: str) -> str:
    escaped = s.replace("\\", "\\\\").replace('"', '\\"')
    return '"' + "".join(ch if ch.isprintable() else f"\\U{ord(ch):08x}" for ch in escaped) + '"'

"""Compression templates and the codebook Theta = {1, ..., K} (paper, "Preliminaries", Fig. 2).

A :class:`Template` is one ``A^theta`` of Eq. (variance) on an odd-sided window; a
:class:`Codebook` holds K of them on one window, theta 1-based; custom codebooks are read
from TOML by :func:`common.codebook_toml.load_codebook`. Which templates are the paper's
and which are ours: ``docs/design.md``, "Compression and the payload". The default codebook
(:func:`default_codebook`, the 7 x 7 Sensor window), one letter per compressed cell in
group order (``SYMBOLS``), ``'.'`` = left out (the tests read these pictures)::

    theta=1 full k=49   theta=2 centre5 k=25  theta=3 fovea k=17  theta=4 arms k=13
    ABCDEFG             .......               AABBBCC             AAAAABB
    HIJKLMN             .ABCDE.               AABBBCC             AAAAABB
    OPQRSTU             .FGHIJ.               DDEFGHH             CCDEFBB
    VWXYZab             .KLMNO.               DDIJKHH             CCGHIBB
    cdefghi             .PQRST.               DDLMNHH             CCJKLBB
    jklmnop             .UVWXY.               OOPPPQQ             CCMMMMM
    qrstuvw             .......               OOPPPQQ             CCMMMMM

    theta=5 blocks k=9  theta=6 quadrants k=5 theta=7 rings k=4   theta=8 rows k=7
    AABBBCC             AAAABBB               AAAAAAA             AAAAAAA
    AABBBCC             AAAABBB               ABBBBBA             BBBBBBB
    DDEEEFF             AAAABBB               ABCCCBA             CCCCCCC
    DDEEEFF             CCCDBBB               ABCDCBA             DDDDDDD
    DDEEEFF             CCCEEEE               ABCCCBA             EEEEEEE
    GGHHHII             CCCEEEE               ABBBBBA             FFFFFFF
    GGHHHII             CCCEEEE               AAAAAAA             GGGGGGG

    theta=9 columns k=7 theta=10 mean k=1
    ABCDEFG             AAAAAAA
    ABCDEFG             AAAAAAA
    ABCDEFG             AAAAAAA
    ABCDEFG             AAAAAAA
    ABCDEFG             AAAAAAA
    ABCDEFG             AAAAAAA
    ABCDEFG             AAAAAAA
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse

from common.errors import TdeError

#: Largest template window side, cells (the paper's Sensor window is 7; the bound keeps a
#: hostile codebook file from asking for a window the size of memory).
MAX_SIDE = 63


class CodebookError(TdeError, ValueError):
    """A template or codebook is malformed; the message names the file, template and fault."""


# Group labels of pictures: group i is drawn as SYMBOLS[i].
SYMBOLS = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789!$%&*+-/:;<=>?@^_~|()[]{}"


@dataclass(frozen=True)
class Template:
    """A compression template theta on an ``height x width`` window (A^theta of Eq. (variance)).

    It partitions (part of) the window into compressed cells ``i in I^theta``.
    ``groups[i]``: window-local row-major indices ``q = r * width + c`` (see
    :mod:`common.grid`) of the finest cells ``j in i`` (stored sorted); cells in no group
    are the paper's grey "no information" area. ``A^theta`` has ``A_ij = 1 / N_i`` for
    ``j in i`` (``N_i = len(groups[i])``), else 0. The group order is the codec's wire
    order. Derived, read-only: ``members`` (all member indices in group order),
    ``member_group`` (the group of each), ``sizes`` (N_i).
    """

    name: str
    height: int
    width: int
    groups: tuple[tuple[int, ...], ...]
    members: np.ndarray = field(init=False, repr=False, compare=False)
    member_group: np.ndarray = field(init=False, repr=False, compare=False)
    sizes: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        where = f"template {self.name!r}"
        if not isinstance(self.name, str) or not self.name:
            raise CodebookError(f"{where}: the name must be a non-empty string")
        for side in ("height", "width"):
            value = getattr(self, side)
            if (not isinstance(value, int) or isinstance(value, bool) or not 1 <= value <= MAX_SIDE
                    or value % 2 == 0):
                raise CodebookError(f"{where}: {side} must be an odd integer in 1..{MAX_SIDE}, "
                                    f"got {value!r}")
        groups = _check_groups(where, self.groups, self.height, self.width)
        object.__setattr__(self, "groups", groups)
        members = np.fromiter((q for g in groups for q in g), dtype=np.int64)
        sizes = np.array([len(g) for g in groups], dtype=np.int64)
        member_group = np.repeat(np.arange(len(groups), dtype=np.int64), sizes)
        for name, arr in (("members", members), ("member_group", member_group), ("sizes", sizes)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def k(self) -> int:
        """k^theta, the number of compressed cells."""
        return len(self.groups)

    @property
    def window(self) -> tuple[int, int]:
        """``(height, width)`` of the window, in cells."""
        return self.height, self.width

    def matrix(self) -> scipy.sparse.csr_matrix:
        """A^theta on the window: shape ``(k, height*width)``, ``A_ij = 1/N_i`` if ``j in i``."""
        data = 1.0 / self.sizes[self.member_group]
        return scipy.sparse.csr_matrix(
            (data, (self.member_group, self.members)), shape=(self.k, self.height * self.width)
        )

    def labels(self) -> np.ndarray:
        """``(height, width)`` int array: the compressed cell of each window cell, -1 = left out."""
        lab = np.full(self.height * self.width, -1, dtype=np.int64)
        lab[self.members] = self.member_group
        return lab.reshape(self.height, self.width)

    def picture(self) -> str:
        """Text picture, one row per line: ``SYMBOLS[i]`` for compressed cell i, ``'.'`` = left out.

        With more groups than symbols, cells are written as space-separated group numbers.
        """
        lab = self.labels()
        if self.k <= len(SYMBOLS):
            return "\n".join("".join("." if i < 0 else SYMBOLS[i] for i in row) for row in lab)
        width = len(str(self.k - 1))
        return "\n".join(
            " ".join("." * width if i < 0 else str(i).rjust(width) for i in row) for row in lab
        )


def _check_groups(where: str, groups: Any, height: int, width: int) -> tuple[tuple[int, ...], ...]:
    """Validate window-local groups: non-empty, inside the window, no cell twice."""
    if isinstance(groups, str | bytes) or not isinstance(groups, Iterable):
        raise CodebookError(f"{where}: groups must be a sequence of index sequences")
    out: list[tuple[int, ...]] = []
    owner: dict[int, int] = {}
    n = height * width
    for i, group in enumerate(groups):
        if isinstance(group, str | bytes) or not isinstance(group, Iterable):
            raise CodebookError(f"{where}: group {i} must be a sequence of cell indices")
        members = tuple(group)
        if not members:
            raise CodebookError(f"{where}: group {i} is empty")
        for q in members:
            if not isinstance(q, int | np.integer) or isinstance(q, bool):
                raise CodebookError(f"{where}: group {i} has a non-integer cell index {q!r}")
            if not 0 <= q < n:
                raise CodebookError(
                    f"{where}: group {i} has cell index {q} outside the {height}x{width} window"
                )
            if q in owner:
                r, c = divmod(int(q), width)
                raise CodebookError(
                    f"{where}: cell ({r}, {c}) is in group {owner[q]} and group {i}"
                    if owner[q] != i
                    else f"{where}: cell ({r}, {c}) is listed twice in group {i}"
                )
            owner[int(q)] = i
        out.append(tuple(sorted(int(q) for q in members)))
    if not out:
        raise CodebookError(f"{where}: no compressed cells (k = 0)")
    return tuple(out)


@dataclass(frozen=True)
class Codebook:
    """The codebook Theta = {1, ..., K} of templates on one window; theta is 1-based."""

    templates: tuple[Template, ...]
    source: str = field(default="<codebook>", compare=False)

    def __post_init__(self) -> None:
        templates = tuple(self.templates)
        if not templates:
            raise CodebookError(f"{self.source}: the codebook has no templates")
        for n, t in enumerate(templates, start=1):
            if not isinstance(t, Template):
                raise CodebookError(f"{self.source}: entry {n} is not a Template")
            if t.window != templates[0].window:
                raise CodebookError(
                    f"{self.source}: template {t.name!r} (theta={n}) has a {t.height}x{t.width}"
                    f" window, template {templates[0].name!r} (theta=1) has"
                    f" {templates[0].height}x{templates[0].width}: mixed window sizes"
                )
        names = [t.name for t in templates]
        dup = sorted({x for x in names if names.count(x) > 1})
        if dup:
            raise CodebookError(f"{self.source}: duplicate template names {dup}")
        object.__setattr__(self, "templates", templates)

    @property
    def window(self) -> tuple[int, int]:
        """``(height, width)`` shared by every template."""
        return self.templates[0].window

    def __len__(self) -> int:
        """K, the number of templates."""
        return len(self.templates)

    @property
    def thetas(self) -> range:
        """Theta = range(1, K + 1)."""
        return range(1, len(self.templates) + 1)

    def template(self, theta: int) -> Template:
        """The template of 1-based index ``theta``; CodebookError if theta is not in Theta."""
        if isinstance(theta, bool) or not isinstance(theta, int | np.integer):
            raise CodebookError(f"{self.source}: theta must be an integer, got {theta!r}")
        if not 1 <= theta <= len(self.templates):
            raise CodebookError(
                f"{self.source}: theta={theta} is not in the codebook (1..{len(self.templates)})"
            )
        return self.templates[int(theta) - 1]

    def theta_of(self, name: str) -> int:
        """1-based theta of the template called ``name``."""
        for n, t in enumerate(self.templates, start=1):
            if t.name == name:
                return n
        raise CodebookError(f"{self.source}: no template named {name!r}")


# -- building templates from pictures -------------------------------------------


def template_from_grid(name: str, grid: str, *, window: tuple[int, int] | None = None) -> Template:
    """Template from a picture; ``window`` checks the size.

    Each non-blank line of ``grid`` is a window row (spaces are ignored), ``'.'`` is a cell
    left out and any other character names a group. Groups are numbered in order of first
    appearance in a row-major scan (in :meth:`Template.picture`, ``A`` is compressed cell 0,
    ``B`` cell 1, ...; see ``SYMBOLS``), so that is also their wire order.
    """
    where = f"template {name!r}"
    if not isinstance(grid, str):
        raise CodebookError(f"{where}: grid must be a string, got {type(grid).__name__}")
    rows = ["".join(line.split()) for line in grid.splitlines()]
    rows = [r for r in rows if r]
    if not rows:
        raise CodebookError(f"{where}: grid is empty")
    widths = {len(r) for r in rows}
    if len(widths) != 1:
        raise CodebookError(f"{where}: grid rows have different lengths {sorted(widths)}")
    height, width = len(rows), len(rows[0])
    if window is not None and (height, width) != tuple(window):
        raise CodebookError(
            f"{where}: grid is {height}x{width}, expected {window[0]}x{window[1]}: wrong grid size"
        )
    order: dict[str, list[int]] = {}
    for r, row in enumerate(rows):
        for c, ch in enumerate(row):
            if ch != ".":
                order.setdefault(ch, []).append(r * width + c)
    return Template(name, height, width, tuple(tuple(g) for g in order.values()))


def template_from_cells(
    name: str, height: int, width: int, groups: Sequence[Sequence[Sequence[int]]]
) -> Template:
    """Template from per-group ``[row, col]`` lists; cells outside the window are errors."""
    where = f"template {name!r}"
    if isinstance(groups, str) or not isinstance(groups, Sequence):
        raise CodebookError(f"{where}: groups must be a list of lists of [row, col] pairs")
    out: list[list[int]] = []
    for i, group in enumerate(groups):
        if isinstance(group, str) or not isinstance(group, Sequence):
            raise CodebookError(f"{where}: group {i} must be a list of [row, col] pairs")
        cells: list[int] = []
        for cell in group:
            if (
                isinstance(cell, str)
                or not isinstance(cell, Sequence)
                or len(cell) != 2
                or not all(isinstance(v, int) and not isinstance(v, bool) for v in cell)
            ):
                raise CodebookError(f"{where}: group {i} has {cell!r}, expected [row, col]")
            r, c = cell
            if not (0 <= r < height and 0 <= c < width):
                raise CodebookError(
                    f"{where}: group {i} has cell ({r}, {c}) outside the {height}x{width} window"
                )
            cells.append(r * width + c)
        out.append(cells)
    return Template(name, height, width, tuple(tuple(g) for g in out))


# -- the default codebook -------------------------------------------------------

_DEFAULT_GRIDS: tuple[tuple[str, str], ...] = (
    ("full", "ABCDEFG HIJKLMN OPQRSTU VWXYZab cdefghi jklmnop qrstuvw"),
    ("centre5", "....... .ABCDE. .FGHIJ. .KLMNO. .PQRST. .UVWXY. ......."),
    ("fovea", "AABBBCC AABBBCC DDEFGHH DDIJKHH DDLMNHH OOPPPQQ OOPPPQQ"),
    ("arms", "AAAAABB AAAAABB CCDEFBB CCGHIBB CCJKLBB CCMMMMM CCMMMMM"),
    ("blocks", "AABBBCC AABBBCC DDEEEFF DDEEEFF DDEEEFF GGHHHII GGHHHII"),
    ("quadrants", "AAAABBB AAAABBB AAAABBB CCCDBBB CCCEEEE CCCEEEE CCCEEEE"),
    ("rings", "AAAAAAA ABBBBBA ABCCCBA ABCDCBA ABCCCBA ABBBBBA AAAAAAA"),
    ("rows", "AAAAAAA BBBBBBB CCCCCCC DDDDDDD EEEEEEE FFFFFFF GGGGGGG"),
    ("columns", "ABCDEFG ABCDEFG ABCDEFG ABCDEFG ABCDEFG ABCDEFG ABCDEFG"),
    ("mean", "AAAAAAA AAAAAAA AAAAAAA AAAAAAA AAAAAAA AAAAAAA AAAAAAA"),
)


def default_codebook() -> Codebook:
    """The 10 templates on the 7 x 7 Sensor window, drawn in the module docstring:

    1 full resolution; 2 the centre 5 x 5 at full resolution, the border left out
    (grey); 3 the centre 3 x 3 at full resolution, the outer ring in 8 blocks;
    4 the centre 3 x 3 at full resolution and four 10-cell pinwheel arms; 5 a
    3 x 3 grid of blocks (2, 3, 2 cells a side); 6 four 12-cell pinwheel quadrants
    around the centre cell; 7 concentric rings, outermost first; 8 the 7 rows and
    9 the 7 columns (k = 7, as the paper states); 10 the whole-window mean.
    """
    templates = tuple(
        template_from_grid(name, grid.replace(" ", "\n"), window=(7, 7))
        for name, grid in _DEFAULT_GRIDS
    )
    return Codebook(templates, source="<default codebook>")


__all__ = [
    "SYMBOLS",
    "Codebook",
    "CodebookError",
    "Template",
    "default_codebook",
    "template_from_cells",
    "template_from_grid",
]


"""Grid maps and the one coordinate convention used everywhere in tde.

A cell is ``(row, col)``, 0-based; ``row`` grows downwards (southwards, the image
convention), ``col`` to the right (eastwards): the paper's start ``(6, 29)`` is row 6,
column 29. A map stores ``values[row, col]`` in a ``(height, width)`` array, traversability
in [0, 1] (1 = not traversable, 0 = free). The flat index, the paper's ``j`` in
``x in [0,1]^N``, is ``j = row * width + col`` (row-major), so ``values.ravel()[j]`` is
``x_j``. A robot observes the odd-sized window centred on it (:func:`window_indices`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.errors import TdeError

Cell = tuple[int, int]


class MapError(TdeError, ValueError):
    """A map or a map file is malformed; the message names the source and the fault."""


@dataclass(frozen=True, eq=False)
class GridMap:
    """A static grid map ``x`` with values in [0, 1] (1 = not traversable, 0 = free).

    ``values[row, col]``; the array is stored read-only. ``source`` names where
    it came from (file path or generator), for messages.
    """

    values: np.ndarray
    source: str = "<array>"

    def __post_init__(self) -> None:
        v = np.array(self.values, dtype=np.float64, copy=True)
        if v.ndim != 2 or v.shape[0] < 1 or v.shape[1] < 1:
            raise MapError(
                f"{self.source}: a map must be a non-empty 2-D array, got shape {v.shape}"
            )
        if not np.all(np.isfinite(v)):
            raise MapError(f"{self.source}: map values must be finite (found NaN or inf)")
        if v.min() < 0.0 or v.max() > 1.0:
            raise MapError(
                f"{self.source}: map values must lie in [0, 1], found range "
                f"[{v.min():.4g}, {v.max():.4g}]"
            )
        v.setflags(write=False)
        object.__setattr__(self, "values", v)

    @property
    def shape(self) -> tuple[int, int]:
        """``(height, width)`` in cells."""
        return self.values.shape  # type: ignore[return-value]

    @property
    def height(self) -> int:
        return self.values.shape[0]

    @property
    def width(self) -> int:
        return self.values.shape[1]

    @property
    def n_cells(self) -> int:
        """The paper's N."""
        return self.values.size

    @property
    def flat(self) -> np.ndarray:
        """The map as the paper's vector ``x`` (row-major, read-only view)."""
        return self.values.reshape(-1)

    def contains(self, cell: Cell) -> bool:
        return 0 <= cell[0] < self.height and 0 <= cell[1] < self.width

    def index(self, cell: Cell) -> int:
        """Flat index ``j = row * width + col`` of ``cell``."""
        if not self.contains(cell):
            raise IndexError(f"cell {cell} is off the {self.height}x{self.width} map")
        return cell[0] * self.width + cell[1]

    def cell(self, j: int) -> Cell:
        """Inverse of :meth:`index`."""
        return divmod(int(j), self.width)  # type: ignore[return-value]

    def __repr__(self) -> str:
        return f"GridMap({self.height}x{self.width}, source={self.source!r})"


def window_origin(center: Cell, size: tuple[int, int]) -> Cell:
    """Top-left cell of the ``(h, w)`` window centred on ``center``."""
    h, w = size
    return center[0] - h // 2, center[1] - w // 2


def window_indices(center: Cell, size: tuple[int, int], shape: tuple[int, int]) -> np.ndarray:
    """Flat map indices of the ``(h, w)`` window centred on ``center``.

    Returns an int64 array of length ``h * w`` in window-local row-major order;
    cells that fall off the map are ``-1``. The window is rows ``center.row - h//2 ..
    center.row + h//2`` and the same for columns (odd sizes); an in-window cell's local
    index is ``q = (row - r0) * w + (col - c0)``, ``(r0, c0)`` the :func:`window_origin`,
    which is how compression templates name cells.
    """
    h, w = size
    H, W = shape
    r0, c0 = window_origin(center, size)
    rows = np.arange(r0, r0 + h)[:, None]
    cols = np.arange(c0, c0 + w)[None, :]
    inside = (rows >= 0) & (rows < H) & (cols >= 0) & (cols < W)
    flat = rows * W + cols
    return np.where(inside, flat, -1).reshape(-1).astype(np.int64)


def window_fits(center: Cell, size: tuple[int, int], shape: tuple[int, int]) -> bool:
    """True when the whole ``(h, w)`` window centred on ``center`` lies on the map."""
    h, w = size
    r0, c0 = window_origin(center, size)
    return r0 >= 0 and c0 >= 0 and r0 + h <= shape[0] and c0 + w <= shape[1]


def chebyshev(a: Cell, b: Cell) -> int:
    """max(|dr|, |dc|), the distance used for neighbourhoods of radius l."""
    return max(abs(a[0] - b[0]), abs(a[1] - b[1]))


def finite_grid(values: np.ndarray, what: str, error: type[Exception]) -> np.ndarray:
    """``values`` as a float64 (H, W) array, or ``error`` naming ``what`` (empty, wrong
    shape, NaN or inf)."""
    x = np.asarray(values, dtype=np.float64)
    if x.ndim != 2 or x.size == 0:
        raise error(f"{what} must be a non-empty (H, W) array, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise error(f"{what} must be finite (found NaN or inf)")
    return x

"""Grid maps from files, resampling, and the built-in default terrain map.

Every loader returns a :class:`common.grid.GridMap` (values in [0, 1], 1 = not traversable)
whose row 0 is the first row of the file (the top of the image); every fault in a file
raises :class:`common.grid.MapError` naming the file. :func:`load_map` dispatches on the
extension: ROS ``map_server`` YAML + PGM (:mod:`common.ros_map`), Moving AI ``.map``, or
``.npy``.
"""

from __future__ import annotations

import functools
import math
import re
import tokenize
import zipfile
from pathlib import Path

import numpy as np
from scipy import ndimage

from common.grid import Cell, GridMap, MapError
from common.ros_map import ROS_MODES, check_map_file, load_ros_map, parse_pgm, read_map_text

_MOVINGAI_FREE = ".GS"
_MOVINGAI_BLOCKED = "@OTW"

#: Default map: block-mean terrain slope at which a cell becomes an obstacle (degrees).
SLOPE_OBSTACLE_DEG = 18.0
#: The most cells a map may be resampled to (4096 x 4096).
MAX_MAP_CELLS = 4096 * 4096
#: Default map: the matplotlib sample DEM it is derived from.
DEM_SAMPLE = "jacksboro_fault_dem.npz"
_EARTH_RADIUS_M = 6_371_000.0


# -- dispatch ------------------------------------------------------------------
def load_map(
    path: str | Path, *, size: tuple[int, int] | None = None, unknown: float = 0.5
) -> GridMap:
    """Load a map file by extension (``.yaml``/``.yml``, ``.map``, ``.npy``; case-insensitive).

    ``size = (rows, cols)`` resamples the result by area-weighted block means
    (:func:`resample`); ``unknown`` is the value of unknown ROS cells.
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext in (".yaml", ".yml"):
        grid = load_ros_map(path, unknown=unknown)
    elif ext == ".map":
        grid = load_movingai_map(path)
    elif ext == ".npy":
        grid = load_npy_map(path)
    else:
        raise MapError(
            f"{path}: unknown map file extension {path.suffix!r}; expected .yaml/.yml "
            "(ROS map_server), .map (Moving AI) or .npy"
        )
    return grid if size is None else resample(grid, size)




# -- Moving AI -------------------------------------------------------------------
def load_movingai_map(path: str | Path) -> GridMap:
    """Load a Moving AI ``.map`` grid (header ``type octile``, ``height``, ``width``, ``map``).

    ``. G S`` are free (0.0), ``@ O T W`` blocked (1.0); any other character is a MapError.
    """
    path = Path(path)
    lines = read_map_text(path, "Moving AI map").splitlines()
    if len(lines) < 4:
        raise MapError(f"{path}: Moving AI header needs 4 lines (type, height, width, map), "
                       f"file has {len(lines)}")
    if _header_field(lines, 0, "type", path) != "octile":
        raise MapError(f"{path}: line 1: expected 'type octile', got {lines[0].strip()!r}")
    height, width = (_header_int(lines, i, key, path) for i, key in ((1, "height"), (2, "width")))
    if lines[3].strip() != "map":
        raise MapError(f"{path}: line 4: expected 'map', got {lines[3].strip()!r}")
    rows = [line.rstrip() for line in lines[4:]]
    while rows and not rows[-1]:
        rows.pop()
    if len(rows) != height:
        raise MapError(f"{path}: {len(rows)} map rows, header says height {height}")
    for r, row in enumerate(rows):
        if len(row) != width:
            raise MapError(f"{path}: map row {r} (line {r + 5}) has {len(row)} characters, "
                           f"header says width {width}")
    chars = np.frombuffer("".join(rows).encode("ascii"), dtype=np.uint8).reshape(height, width)
    lut = np.full(256, np.nan)
    lut[np.frombuffer(_MOVINGAI_FREE.encode(), np.uint8)] = 0.0
    lut[np.frombuffer(_MOVINGAI_BLOCKED.encode(), np.uint8)] = 1.0
    values = lut[chars]
    if np.isnan(values).any():
        r, c = np.argwhere(np.isnan(values))[0]
        raise MapError(f"{path}: map row {r}, col {c} (line {r + 5}): unknown character "
                       f"{chr(chars[r, c])!r} (free: {_MOVINGAI_FREE}, blocked: "
                       f"{_MOVINGAI_BLOCKED})")
    return GridMap(values, source=str(path))


def _header_field(lines: list[str], i: int, key: str, path: Path) -> str:
    parts = lines[i].split()
    if len(parts) != 2 or parts[0] != key:
        raise MapError(f"{path}: line {i + 1}: expected '{key} <value>', got {lines[i].strip()!r}")
    return parts[1]


def _header_int(lines: list[str], i: int, key: str, path: Path) -> int:
    value = _header_field(lines, i, key, path)
    if not re.fullmatch(r"[0-9]{1,9}", value) or int(value) < 1:
        raise MapError(f"{path}: line {i + 1}: {key} must be a positive integer (at most 9 "
                       f"digits), got {value[:20]!r}")
    return int(value)


# -- .npy ------------------------------------------------------------------------
def load_npy_map(path: str | Path) -> GridMap:
    """Load a 2-D bool or real ``.npy`` array with values in [0, 1] (no pickles)."""
    path = Path(path)
    check_map_file(path, ".npy file")
    try:
        with path.open("rb") as f:
            magic = f.read(6)
    except OSError as e:
        raise MapError(f"{path}: cannot read .npy file: {e.strerror or e}") from None
    if magic.startswith(b"PK\x03\x04"):
        raise MapError(f"{path}: holds an .npz archive, expected a single .npy array")
    if magic != b"\x93NUMPY":  # numpy would blame pickles, and suggest unpickling the file
        raise MapError(f"{path}: not a valid .npy array file (no NumPy header)")
    try:  # memory-mapped, so a header that claims more data than the file holds fails cleanly
        loaded = np.load(path, mmap_mode="r", allow_pickle=False)
    except OSError as e:
        raise MapError(f"{path}: cannot read .npy file: {e.strerror or e}") from None
    except (ValueError, EOFError, zipfile.BadZipFile, SyntaxError, tokenize.TokenError,
            TypeError, OverflowError) as e:  # numpy parses the header as a Python literal
        raise MapError(f"{path}: not a valid .npy array file ({type(e).__name__}: "
                       f"{str(e)[:200]})") from None
    if not isinstance(loaded, np.ndarray):
        loaded.close()
        raise MapError(f"{path}: holds an .npz archive, expected a single .npy array")
    if loaded.dtype.kind not in "biuf" or loaded.dtype.fields is not None:
        raise MapError(f"{path}: array dtype {loaded.dtype} is not bool or real numbers")
    if loaded.ndim != 2:
        raise MapError(f"{path}: expected a 2-D array, got shape {loaded.shape}")
    return GridMap(np.array(loaded, dtype=np.float64), source=str(path))


# -- resampling --------------------------------------------------------------------
def resample(grid: GridMap, size: tuple[int, int]) -> GridMap:
    """Resample ``grid`` to ``size = (rows, cols)`` by area-weighted block means.

    Target cell ``(i, k)`` averages the source area it covers, each source cell
    weighted by its overlap with the target cell; when the sizes divide this is
    the exact mean of each ``(H/h) x (W/w)`` block. Works for up-sampling too.
    """
    h, w = _check_size(size, grid.source)
    values = np.clip(block_mean(grid.values, (h, w)), 0.0, 1.0)
    return GridMap(values, source=f"{grid.source} resampled to {h}x{w}")


def block_mean(values: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Area-weighted block means of any 2-D float array (see :func:`resample`)."""
    (H, W), (h, w) = values.shape, size
    if H % h == 0 and W % w == 0:
        return values.reshape(h, H // h, w, W // w).mean(axis=(1, 3))
    return _overlap_weights(H, h) @ values @ _overlap_weights(W, w).T


def _overlap_weights(n_src: int, n_dst: int) -> np.ndarray:
    """``(n_dst, n_src)``: row i = overlap of source cells with target interval i, normalised."""
    i = np.arange(n_dst)[:, None]
    k = np.arange(n_src)[None, :]
    lo, hi = i * n_src / n_dst, (i + 1) * n_src / n_dst
    overlap = np.clip(np.minimum(hi, k + 1) - np.maximum(lo, k), 0.0, None)
    return overlap / overlap.sum(axis=1, keepdims=True)


def _check_size(size: object, source: str) -> tuple[int, int]:
    ok = (isinstance(size, tuple | list) and len(size) == 2
          and all(isinstance(n, int | np.integer) and not isinstance(n, bool) and n >= 1
                  for n in size))
    if not ok:
        raise MapError(f"{source}: resample size must be two positive integers (rows, cols), "
                       f"got {size!r}")
    h, w = int(size[0]), int(size[1])  # type: ignore[index]
    if h * w > MAX_MAP_CELLS:
        raise MapError(f"{source}: resample size {h}x{w} has more than the {MAX_MAP_CELLS} "
                       "cells a map may have")
    return h, w


# -- the default map ---------------------------------------------------------------
def default_map(size: int | tuple[int, int] = 64) -> GridMap:
    """The built-in ``size x size`` (or ``(rows, cols)``) terrain map, derived from
    matplotlib's Jacksboro DEM at that resolution (``--map-size`` without ``--map``).

    ``jacksboro_fault_dem.npz`` (344 x 403 elevations in metres, 3 arc-second
    spacing ``dx``, ``dy`` in degrees) is used whole, rows in stored order:

    1. spacing in metres on a sphere of radius 6371 km: ``dy_m = dy * pi/180 * R``,
       ``dx_m = dx * pi/180 * R * cos(mid latitude)`` (about 92.7 m and 74.4 m);
    2. slope ``s = atan(|grad z|)`` in degrees, with ``np.gradient(z, dy_m, dx_m)``;
    3. area-weighted block means of ``s`` onto ``size x size`` cells (:func:`block_mean`;
       at 64 each cell is about 5.4 x 6.3 DEM pixels, roughly 500 m x 470 m);
    4. traversability ``x = s / (2 s_obs)`` for ``s < s_obs`` (so free cells cost
       [0, 0.5), below eps = 0.501) and ``x = 1.0`` (obstacle) for ``s >= s_obs``,
       with ``s_obs = SLOPE_OBSTACLE_DEG = 18``.

    At 64 x 64: 22.5 % obstacles, no block slope within 0.001 degrees of s_obs;
    the paper's start (6, 29) and goal (43, 25) are free and 4-connected, the
    shortest 4-connected free path has 89 moves against a Manhattan distance of 41.
    Deterministic and cached; the returned values are read-only.
    """
    if isinstance(size, tuple | list):
        h, w = _check_size(size, "default_map")
    elif isinstance(size, bool) or not isinstance(size, int) or size < 1:
        raise MapError(f"default_map: size must be a positive integer, got {size!r}")
    else:
        h = w = int(size)
    return _default_map(h, w)


@functools.lru_cache(maxsize=8)
def _default_map(h: int, w: int) -> GridMap:
    slope = block_mean(_dem_slope_deg(), (h, w))
    values = np.where(slope >= SLOPE_OBSTACLE_DEG, 1.0, slope / (2.0 * SLOPE_OBSTACLE_DEG))
    name = f"default_map({h})" if h == w else f"default_map(({h}, {w}))"
    return GridMap(values, source=f"{name} from matplotlib {DEM_SAMPLE}")


def _dem_slope_deg() -> np.ndarray:
    """Terrain slope (degrees) at every pixel of the Jacksboro DEM (steps 1-2 above)."""
    from matplotlib import cbook  # lazy: only the default map needs matplotlib

    src = f"matplotlib sample data {DEM_SAMPLE}"
    try:
        dem = cbook.get_sample_data(DEM_SAMPLE)
    except (OSError, ValueError) as e:
        raise MapError(f"{src}: cannot load: {e}") from None
    with dem:
        missing = {"elevation", "dx", "dy", "ymin", "ymax"} - set(dem.files)
        if missing:
            raise MapError(f"{src}: missing keys {sorted(missing)} (has {sorted(dem.files)})")
        z = np.asarray(dem["elevation"], dtype=np.float64)
        dx, dy, y0, y1 = (float(dem[k]) for k in ("dx", "dy", "ymin", "ymax"))
    if z.ndim != 2 or min(z.shape) < 2 or not (dx > 0 and dy > 0):
        raise MapError(f"{src}: unexpected elevation shape {z.shape} or spacing ({dx}, {dy})")
    dy_m = math.radians(dy) * _EARTH_RADIUS_M
    dx_m = math.radians(dx) * _EARTH_RADIUS_M * math.cos(math.radians((y0 + y1) / 2))
    dz_drow, dz_dcol = np.gradient(z, dy_m, dx_m)
    return np.degrees(np.arctan(np.hypot(dz_drow, dz_dcol)))


# -- cells ---------------------------------------------------------------------
def parse_cell(text: str) -> Cell:
    """Parse ``"row,col"`` (blanks and enclosing parentheses allowed) into ``(row, col)``."""
    body = text.strip() if isinstance(text, str) else ""
    if body.startswith("(") and body.endswith(")"):
        body = body[1:-1]
    m = re.fullmatch(r"\s*([0-9]+)\s*,\s*([0-9]+)\s*", body)
    if m is None:
        raise MapError(f"cell {text!r}: expected 'row,col' with two non-negative integers, "
                       "e.g. '6,29'")
    return int(m[1]), int(m[2])


def check_start_goal(
    grid: GridMap, start: Cell, goal: Cell, *, eps: float, connectivity: int = 4
) -> None:
    """Raise MapError unless start and goal are on the map, free and connected.

    Free means ``x <= eps`` (the paper's P_eps of Eq. (cell_cost)); connected means a
    path of free cells with ``connectivity`` 4 (edge) or 8 (edge or corner) neighbours.
    """
    if connectivity not in (4, 8):
        raise MapError(f"connectivity must be 4 or 8, got {connectivity!r}")
    for name, cell in (("start", start), ("goal", goal)):
        if not (isinstance(cell, tuple | list) and len(cell) == 2 and all(
                isinstance(v, int | np.integer) and not isinstance(v, bool) for v in cell)):
            raise MapError(f"{grid.source}: {name} must be a (row, col) pair of integers, "
                           f"got {cell!r}")
        if not grid.contains(cell):
            raise MapError(f"{grid.source}: {name} {tuple(cell)} is off the "
                           f"{grid.height}x{grid.width} map")
        value = grid.values[cell[0], cell[1]]
        if value > eps:
            raise MapError(f"{grid.source}: {name} {tuple(cell)} is blocked: "
                           f"value {value:.4g} > eps {eps}")
    structure = ndimage.generate_binary_structure(2, 1 if connectivity == 4 else 2)
    labels, _ = ndimage.label(grid.values <= eps, structure=structure)
    if labels[start[0], start[1]] != labels[goal[0], goal[1]]:
        raise MapError(f"{grid.source}: start {tuple(start)} and goal {tuple(goal)} are not "
                       f"connected through cells with value <= eps {eps} "
                       f"({connectivity}-connected)")


__all__ = [
    "DEM_SAMPLE", "ROS_MODES", "SLOPE_OBSTACLE_DEG", "block_mean", "check_start_goal",
    "default_map", "load_map", "load_movingai_map", "load_npy_map", "load_ros_map",
    "parse_cell", "parse_pgm", "resample",
]

"""Start and goal pairs drawn by a fixed rule, for experiments on a user's map.

The rule (:func:`draw_start_goal`) was written down before any result was looked at
(``docs/results.md``, "Real maps at their own resolution"); the Sensors' starts are then
drawn as in the paper's experiments, near the start
(:func:`common.methods.draw_sensor_starts`), from their own stream.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from common.grid import Cell, GridMap, MapError

#: Third seed word of the start/goal stream (the Sensor starts use ``[seed, i]``).
PAIR_STREAM = 1
#: Redraws before a map is declared to have no pair far enough apart.
#: (Any region of two or more cells has a far enough pair: its longer side's ends are at
#: least max(h, w) - 1 >= (h + w) / 4 apart.)
MAX_DRAWS = 10_000


def free_region(grid: GridMap, *, eps: float, connectivity: int = 4) -> np.ndarray:
    """``(n, 2)`` cells of the largest connected region of cells with ``x <= eps``."""
    free = np.asarray(grid.values) <= eps
    structure = ndimage.generate_binary_structure(2, 1 if connectivity == 4 else 2)
    labels, n = ndimage.label(free, structure=structure)
    if n == 0:
        raise MapError(f"{grid.source}: no traversable cell (x <= eps = {eps})")
    sizes = np.bincount(labels.ravel())[1:]
    return np.argwhere(labels == 1 + int(np.argmax(sizes)))


def min_pair_distance(cells: np.ndarray) -> float:
    """Half the mean side of the bounding box of ``cells`` ``(n, 2)``, ``(h + w) / 4``."""
    h, w = (cells.max(axis=0) - cells.min(axis=0) + 1).tolist()
    return (h + w) / 4


def draw_start_goal(grid: GridMap, seed: int, i: int, *, eps: float,
                    connectivity: int = 4) -> tuple[Cell, Cell]:
    """Episode ``i``'s (start, goal) by the fixed rule.

    The candidates are the traversable cells (``x <= eps``) of the largest connected free
    region (4- or 8-connected as the Actor moves), so that every pair has a free path.
    Start and goal are drawn uniformly from them with
    ``numpy.random.default_rng([seed, i, PAIR_STREAM])``, redrawing until the pair is at
    least half the map apart: Manhattan distance ``>= (h + w) / 4``, half the mean side of
    the region's bounding box (``h x w`` cells; the whole map for most maps, the mapped
    part of a SLAM map whose unknown cells are walls). MapError if no such pair comes.
    """
    cells = free_region(grid, eps=eps, connectivity=connectivity)
    need = min_pair_distance(cells)
    rng = np.random.default_rng([seed, i, PAIR_STREAM])
    for _ in range(MAX_DRAWS):
        a, b = rng.choice(len(cells), size=2, replace=False) if len(cells) > 1 else (0, 0)
        s, g = cells[a], cells[b]
        if abs(int(s[0]) - int(g[0])) + abs(int(s[1]) - int(g[1])) >= need:
            return (int(s[0]), int(s[1])), (int(g[0]), int(g[1]))
    raise MapError(f"{grid.source}: no two cells of its largest free region lie {need:g} "
                   f"cells apart (half its extent) in {MAX_DRAWS} draws")

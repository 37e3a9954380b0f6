"""Path weights around the Actor's path, Eq. (path_weights), and the reward R_t, Eq. (reward).

``w(p) = (|pi_d| / |pi*|) exp(-d^2 / (2 v))``: ``d`` the Euclidean distance in cells from
``p`` to the nearest path node, ``|pi_d|`` the nodes from the Actor's cell (counted as 1)
to that node; ties go to the node nearest the goal, an empty path gives zeros
(:func:`path_weights`). Computed in exact integer arithmetic, equal bit for bit to the
direct minimum over all (cell, node) pairs, :func:`nearest_node_pairs` (the reference).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import numpy as np
from scipy import ndimage

from common.errors import TdeError
from common.grid import Cell

#: Upper bound on the number of (cell, path node) pairs held at once (the reference
#: :func:`nearest_node_pairs`), and on the cells whose circle points are held at once.
_CHUNK_PAIRS = 1 << 18


class WeightsError(TdeError, ValueError):
    """Bad input to the path weights or the reward; the message names what is wrong."""


def path_weights(path: Sequence[Cell], shape: tuple[int, int], *, v: float) -> np.ndarray:
    """Eq. (path_weights): the ``(H, W)`` array of weights ``w_t(p)`` in [0, 1] (unitless).

    ``path`` is the Actor's current path ``pi*_t`` as ``(row, col)`` cells from
    its current cell to the goal; ``v`` (cells^2) sets the width of the region
    of interest. For every map cell ``p``::

        w(p) = (|pi_d| / |pi*|) * exp(-d^2 / (2 v)),   d = min_{p_pi in pi*} ||p - p_pi||,

    ``d`` between cell indices ``(row, col)``, ``|pi*| = len(path)`` (start and goal
    included), ``|pi_d| = k + 1`` for the minimising node ``path[k]``. Ties in the argmin
    (several nodes at the same ``d``, compared as exact integer squared distances) go to
    the largest index, the node nearest the goal; a cell that appears twice in the path is
    one node per appearance, so its later one wins. An empty path gives zeros.

    ``d^2`` is scipy's exact Euclidean feature transform (Maurer's algorithm, integer
    coordinates); the node index comes from every lattice point at exactly that distance
    (the circle ``dr^2 + dc^2 = d^2`` around the cell), the largest index among the nodes
    found there, and only where ``exp(-d^2 / 2v)`` is not 0 (elsewhere the weight is 0
    whatever the node).
    """
    H, W = _check_shape(shape)
    if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
        raise WeightsError(f"path weight width v must be finite and > 0, got {v!r}")
    nodes = _check_path(path, (H, W))
    if len(nodes) == 0:
        return np.zeros((H, W))
    d2, last = _nearest_d2(nodes, (H, W))
    gauss = np.exp(-d2 / (2.0 * v))
    # where gauss is 0 the weight is 0 whatever the node: those cells keep k = 0
    k = _last_nearest((H, W), d2, last, gauss > 0.0)
    weights = (k + 1) / len(nodes) * gauss
    return weights.reshape(H, W)


def task_driven_reward(weights: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Eq. (reward): ``R_t = W_t o h_t`` (Hadamard product), an ``(H, W)`` array.

    ``weights`` is the ``(H, W)`` output of :func:`path_weights`; ``h`` is the
    uncertainty bound of Eq. (bounds), either ``(H, W)`` or flat ``(H * W,)``
    in the row-major order of :mod:`common.grid`. Units: those of ``h``.
    """
    w = np.asarray(weights, dtype=np.float64)
    hh = np.asarray(h, dtype=np.float64)
    if w.ndim != 2:
        raise WeightsError(f"weights must be an (H, W) array, got shape {w.shape}")
    if hh.shape != w.shape and not (hh.ndim == 1 and hh.size == w.size):
        raise WeightsError(f"uncertainty h has shape {hh.shape}, expected {w.shape} or ({w.size},)")
    if not (np.all(np.isfinite(w)) and np.all(np.isfinite(hh))):
        raise WeightsError("weights and uncertainty h must be finite (found NaN or inf)")
    return w * hh.reshape(w.shape)


def _nearest_d2(nodes: np.ndarray, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """For every flat cell: the squared distance to the nearest node (float64, an exact
    integer), and ``last``: the largest index at which the path visits the cell (-1 for
    cells off the path).

    scipy's Euclidean feature transform (Maurer et al. 2003, exact for integer
    coordinates) names one nearest node cell; ``d^2`` is recomputed from it in integers.
    """
    H, W = shape
    last = np.full(H * W, -1, dtype=np.int64)
    np.maximum.at(last, nodes[:, 0] * W + nodes[:, 1], np.arange(len(nodes)))
    fr, fc = ndimage.distance_transform_edt(
        (last < 0).reshape(H, W), return_distances=False, return_indices=True)
    rows, cols = np.indices((H, W), dtype=np.int64)
    d2 = (rows - fr) ** 2 + (cols - fc) ** 2
    return d2.reshape(-1).astype(np.float64), last


def _last_nearest(shape: tuple[int, int], d2: np.ndarray, last: np.ndarray,
                  need: np.ndarray) -> np.ndarray:
    """For every flat cell with ``need``: the largest index of a node at squared distance
    exactly ``d2`` (the nearest ones); 0 elsewhere.

    Every lattice offset ``(dr, dc)`` with ``dr^2 + dc^2 = d2`` is looked up in ``last``
    (the map padded by the largest radius, so no bounds test), cells sorted by how many
    offsets their circle has so that round ``j`` takes the ``j``-th offset of a prefix.
    """
    H, W = shape
    k = np.zeros(H * W, dtype=np.int64)
    cells = np.flatnonzero(need)
    if cells.size == 0:
        return k
    dist = d2[cells].astype(np.int64)
    radius = math.isqrt(int(dist.max()))
    radius += radius * radius < int(dist.max())  # ceil: every circle fits the square
    off_r, off_c, start = _circle_points(radius)
    Wp = W + 2 * radius
    # int32 indices and node numbers while they fit (half the memory traffic)
    small = (H + 2 * radius) * Wp < 2**31 and last.max() < 2**31
    itype = np.int32 if small else np.int64
    padded = np.full((H + 2 * radius, Wp), -1, dtype=itype)
    padded[radius:radius + H, radius:radius + W] = last.reshape(H, W)
    padded = padded.reshape(-1)
    offsets = (off_r.astype(np.int64) * Wp + off_c).astype(itype)
    lo = start[dist].astype(itype)
    count = start[dist + 1] - lo  # >= 1: the feature node lies on the circle
    for a in range(0, cells.size, _CHUNK_PAIRS):
        c, lo_c, n_c = cells[a:a + _CHUNK_PAIRS], lo[a:a + _CHUNK_PAIRS], count[a:a + _CHUNK_PAIRS]
        order = np.argsort(-n_c, kind="stable")
        c, lo_c, n_c = c[order], lo_c[order], n_c[order]
        r, col = np.divmod(c, W)
        base = ((r + radius) * Wp + (col + radius)).astype(itype)
        best = np.full(c.size, -1, dtype=itype)
        # cells with more than j offsets: a prefix, as n_c is descending
        prefix = np.searchsorted(-n_c, -np.arange(int(n_c[0])), side="left")
        for j, m in enumerate(prefix.tolist()):
            np.maximum(best[:m], padded[base[:m] + offsets[lo_c[:m] + j]], out=best[:m])
        k[c] = best
    return k


@functools.lru_cache(maxsize=8)
def _circle_points(radius: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lattice offsets ``(dr, dc)`` with ``|dr|, |dc| <= radius``, sorted by ``dr^2 + dc^2``,
    and ``start``: the offsets at squared distance ``s <= radius^2`` are
    ``start[s]:start[s + 1]`` (complete: such a circle lies inside the square)."""
    dr, dc = np.mgrid[-radius:radius + 1, -radius:radius + 1]
    dr, dc = dr.ravel(), dc.ravel()
    s = dr * dr + dc * dc
    order = np.argsort(s, kind="stable")
    start = np.searchsorted(s[order], np.arange(radius * radius + 2))
    out = dr[order], dc[order], start
    for a in out:
        a.setflags(write=False)
    return out


def nearest_node_pairs(nodes: np.ndarray, shape: tuple[int, int]
                       ) -> tuple[np.ndarray, np.ndarray]:
    """For every flat cell: squared distance to the nearest node, and that node's index.

    The reference formulation (what :func:`path_weights` computes faster): ties go to
    the largest node index, the argmin (first minimum) running over the reversed path.
    Exact integer arithmetic (int32 while squared distances fit),
    chunked over cells so at most ``_CHUNK_PAIRS`` distances are held at once.
    """
    H, W = shape
    dtype = np.int32 if max(H, W) < 30_000 else np.int64
    rows, cols = np.divmod(np.arange(H * W, dtype=dtype), dtype(W))
    rev = nodes[::-1].astype(dtype)
    n = len(nodes)
    k = np.empty(H * W, dtype=np.int64)
    step = max(1, _CHUNK_PAIRS // n)
    for lo in range(0, H * W, step):
        dr = rows[lo : lo + step, None] - rev[None, :, 0]
        dc = cols[lo : lo + step, None] - rev[None, :, 1]
        dr *= dr
        dc *= dc
        dr += dc
        k[lo : lo + step] = n - 1 - np.argmin(dr, axis=1)
    d2 = (rows - nodes[k, 0]) ** 2 + (cols - nodes[k, 1]) ** 2
    return d2.astype(np.float64), k


def _check_shape(shape: tuple[int, int]) -> tuple[int, int]:
    try:
        H, W = (int(s) for s in shape)
    except (TypeError, ValueError):
        raise WeightsError(f"shape must be (H, W), got {shape!r}") from None
    if H < 1 or W < 1:
        raise WeightsError(f"shape must be positive, got {(H, W)}")
    return H, W


def _check_path(path: Sequence[Cell], shape: tuple[int, int]) -> np.ndarray:
    """The path as an ``(n, 2)`` int64 array, every node checked to lie on the map."""
    cells = list(path)
    if not cells:
        return np.zeros((0, 2), dtype=np.int64)
    try:
        nodes = np.asarray(cells)
    except ValueError:  # ragged
        nodes = np.zeros(0)
    if nodes.ndim != 2 or nodes.shape[1] != 2 or nodes.dtype.kind not in "iu":
        raise WeightsError(
            f"path must be a sequence of integer (row, col) cells, got {cells[:3]!r} ..."
        )
    nodes = nodes.astype(np.int64)
    off = (nodes < 0).any(axis=1) | (nodes[:, 0] >= shape[0]) | (nodes[:, 1] >= shape[1])
    if np.any(off):
        i = int(np.argmax(off))
        raise WeightsError(
            f"path[{i}] {tuple(nodes[i].tolist())} is off the {shape[0]}x{shape[1]} map"
        )
    return nodes

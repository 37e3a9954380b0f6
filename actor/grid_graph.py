"""The Path Planner's graphs (:mod:`actor.planner`) in scipy's CSR form.

:func:`grid_edges` lists the directed edges of the 4- or 8-connected grid between allowed
cells in the order of a canonical CSR matrix (:func:`all_grid_edges`: every cell, cached),
:func:`csr_from_edges` builds the adjacency from them without scipy's COO detour, and
:func:`bfs_depth` gives the unweighted shortest-path length (edges) of every vertex from a
root, what ``dijkstra(unweighted=True)`` gives. Cells are flat ``row * W + col`` indices;
moves are ``(d_row, d_col)`` pairs.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order

Move = tuple[int, int]


def grid_edges(
    shape: tuple[int, int], moves: Sequence[Move], allowed: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Directed edges (flat source, flat destination) between allowed cells, all moves,
    ordered by source, then destination (the order of a canonical CSR matrix)."""
    H, W = shape
    rows, cols = np.indices(shape)
    srcs, dsts = [], []
    for dr, dc in moves:
        r2, c2 = rows + dr, cols + dc
        ok = (r2 >= 0) & (r2 < H) & (c2 >= 0) & (c2 < W) & allowed
        ok[ok] &= allowed[r2[ok], c2[ok]]
        srcs.append((rows * W + cols)[ok])
        dsts.append((r2 * W + c2)[ok])
    src, dst = np.concatenate(srcs), np.concatenate(dsts)
    order = np.lexsort((dst, src))
    return src[order], dst[order]


@functools.lru_cache(maxsize=16)
def all_grid_edges(
    shape: tuple[int, int], moves: tuple[Move, ...]
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`grid_edges` between all cells (read-only arrays, cached: the graph of every
    plan that may cross blocked cells)."""
    src, dst = grid_edges(shape, moves, np.ones(shape, dtype=bool))
    src.setflags(write=False)
    dst.setflags(write=False)
    return src, dst


def csr_from_edges(src: np.ndarray, dst: np.ndarray, weight: np.ndarray, n: int) -> sp.csr_matrix:
    """Sparse ``(n, n)`` adjacency from edges in :func:`grid_edges` order, built directly in
    canonical CSR form (what the COO route gives); explicit zero weights stay edges
    (scipy's csgraph convention)."""
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(src, minlength=n), out=indptr[1:])
    return sp.csr_matrix((weight, dst, indptr), shape=(n, n))


def bfs_depth(graph: sp.csr_matrix, root: int) -> np.ndarray:
    """Unweighted shortest-path lengths from ``root`` (float, inf where unreachable), what
    ``dijkstra(unweighted=True)`` gives, without its heap: the depths of the breadth-first
    tree. A first-in first-out search lists the cells level by level, each level the
    children of the one before, so the levels are runs of the order; the depths are
    checked against the tree (``depth[v] == depth[pred[v]] + 1``), and found by pointer
    jumping (:func:`jump_depth`) instead should that ever fail."""
    n = graph.shape[0]
    order, pred = breadth_first_order(graph, root, directed=True, return_predecessors=True)
    pos = np.empty(n, dtype=np.int64)
    pos[order] = np.arange(order.size)
    parent = pos[pred[order[1:]]]  # position of each listed cell's parent (root excluded)
    ends = [1]
    while ends[-1] < order.size:  # level L + 1: the cells whose parent lies in level L
        ends.append(1 + int(np.searchsorted(parent, ends[-1], side="left")))
        if ends[-1] <= ends[-2]:
            break  # not a level-ordered list: fall back below
    depth = np.zeros(n, dtype=np.int64)
    if ends[-1] == order.size:
        depth[order] = np.repeat(np.arange(len(ends)), np.diff([0, *ends]))
    if not np.array_equal(depth[order[1:]], depth[pred[order[1:]]] + 1):
        depth = jump_depth(order, pred, n)
    out = np.full(n, np.inf)
    out[order] = depth[order]
    return out


def jump_depth(order: np.ndarray, pred: np.ndarray, n: int) -> np.ndarray:
    """Depths (edges from the root, int) of the tree ``pred`` of ``n`` vertices (those
    listed in ``order``, root first; 0 for the others), by pointer jumping."""
    up = np.arange(n)
    up[order[1:]] = pred[order[1:]]  # the root and unlisted cells point at themselves
    depth = np.zeros(n, dtype=np.int64)
    depth[order[1:]] = 1
    while True:  # depth[v]: edges from v up to up[v]; jump until every up[v] is the root
        nxt = up[up]
        if np.array_equal(nxt, up):
            return depth
        depth += depth[up]
        up = nxt

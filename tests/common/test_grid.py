"""The one coordinate convention: (row, col), flat j = row * width + col, centred windows."""

from __future__ import annotations

import numpy as np
import pytest

from common.grid import GridMap, MapError, chebyshev, window_fits, window_indices


def test_flat_index_is_row_major() -> None:
    g = GridMap(np.arange(12, dtype=float).reshape(3, 4) / 11)
    assert g.shape == (3, 4) and g.n_cells == 12
    assert g.index((1, 2)) == 6
    assert g.cell(6) == (1, 2)
    assert g.flat[g.index((2, 3))] == g.values[2, 3]
    with pytest.raises(IndexError):
        g.index((3, 0))


def test_values_are_read_only_copies() -> None:
    a = np.zeros((2, 2))
    g = GridMap(a)
    a[0, 0] = 1.0
    assert g.values[0, 0] == 0.0
    with pytest.raises(ValueError):
        g.values[0, 0] = 1.0


@pytest.mark.parametrize("bad", [np.full((2, 2), 1.5), np.full((2, 2), np.nan), np.zeros(3)])
def test_bad_values_are_refused_with_the_source(bad) -> None:
    with pytest.raises(MapError, match=r"demo\.npy"):
        GridMap(bad, source="demo.npy")


def test_window_indices_centred_and_clipped() -> None:
    idx = window_indices((1, 1), (3, 3), (4, 5))
    assert idx.tolist() == [0, 1, 2, 5, 6, 7, 10, 11, 12]
    edge = window_indices((0, 0), (3, 3), (4, 5))
    assert edge.tolist() == [-1, -1, -1, -1, 0, 1, -1, 5, 6]
    assert window_fits((3, 3), (7, 7), (7, 7))
    assert not window_fits((2, 3), (7, 7), (7, 7))


def test_chebyshev() -> None:
    assert chebyshev((0, 0), (2, -3)) == 3

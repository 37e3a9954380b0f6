"""What a robot knows about the map: received abstractions and exact observations.

An :class:`Abstraction` is one received triplet ``(o, V, theta)`` placed on the map at the
sender's position, the set ``C^theta`` of Eq. (constraints_abstraction); a
:class:`ConstraintSet` is the intersection the decoder works on, the Sensor's ``C_t^s`` or
the Actor's ``C_t^A`` (every Sensor's abstractions plus its exact observations
``alpha_j x = o_j``). A quantised value carries a half-step tolerance (``mean_tol``,
``var_tol``); both are 0 in the paper's exact model.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, eq=False)
class Abstraction:
    """A received abstraction: compressed cells ``i`` with members, ``o_i`` and ``V_i``.

    ``cells[m]`` is the flat map index of member ``m`` and ``group[m]`` the
    compressed cell (0 .. k-1) it belongs to; every compressed cell has at
    least one member and no cell appears twice. ``variance`` is None when the
    variance is not transmitted (the AS baseline). Units: map values in [0, 1],
    variances in [0, 1/4].
    """

    theta: int
    cells: np.ndarray
    group: np.ndarray
    mean: np.ndarray
    variance: np.ndarray | None
    mean_tol: float = 0.0
    var_tol: float = 0.0
    sender: int = -1
    t: int = -1

    def __post_init__(self) -> None:
        cells = np.asarray(self.cells, dtype=np.int64).reshape(-1)
        group = np.asarray(self.group, dtype=np.int64).reshape(-1)
        mean = np.asarray(self.mean, dtype=np.float64).reshape(-1)
        if cells.shape != group.shape:
            raise ValueError("cells and group must have the same length")
        k = mean.shape[0]
        if group.size and (group.min() < 0 or group.max() >= k):
            raise ValueError("group ids must lie in 0 .. k-1")
        if np.unique(cells).size != cells.size:
            raise ValueError("a finest cell appears in two compressed cells")
        sizes = np.bincount(group, minlength=k)
        if k and sizes.min() == 0:
            raise ValueError("every compressed cell needs at least one member")
        for arr in (cells, group, mean, sizes):
            arr.setflags(write=False)
        object.__setattr__(self, "cells", cells)
        object.__setattr__(self, "group", group)
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "sizes", sizes)
        if self.variance is not None:
            var = np.asarray(self.variance, dtype=np.float64).reshape(-1)
            if var.shape != mean.shape:
                raise ValueError("variance must have one entry per compressed cell")
            var.setflags(write=False)
            object.__setattr__(self, "variance", var)

    sizes: np.ndarray = field(init=False, repr=False)

    @property
    def k(self) -> int:
        """k^theta, the number of compressed cells."""
        return int(self.mean.shape[0])

    def members(self, i: int) -> np.ndarray:
        """Flat map indices of the finest cells in compressed cell ``i``."""
        return self.cells[self.group == i]


class ConstraintSet:
    """The intersection of received abstractions and exact observations (C_t^s or C_t^A).

    ``exact`` holds the exactly observed value of every cell, NaN where the
    cell was never observed directly. Adding is cheap; the decoder keeps its
    own caches keyed on what was added.
    """

    def __init__(self, n_cells: int) -> None:
        self.n_cells = int(n_cells)
        self.abstractions: list[Abstraction] = []
        self.exact = np.full(self.n_cells, np.nan)

    def add(self, abstraction: Abstraction) -> None:
        if abstraction.cells.size and (
            abstraction.cells.min() < 0 or abstraction.cells.max() >= self.n_cells
        ):
            raise ValueError("abstraction refers to cells off the map")
        self.abstractions.append(abstraction)

    def observe_exact(self, cells: np.ndarray, values: np.ndarray) -> None:
        """Record exact observations ``alpha_j x = o_j`` (the Actor's own view)."""
        cells = np.asarray(cells, dtype=np.int64)
        self.exact[cells] = np.asarray(values, dtype=np.float64)

    def copy(self) -> ConstraintSet:
        other = ConstraintSet(self.n_cells)
        other.abstractions = list(self.abstractions)
        other.exact = self.exact.copy()
        return other

    def __len__(self) -> int:
        return len(self.abstractions)

"""The encoder's decoder: a growing constraint set with cached component solutions.

:class:`IncrementalDecoder` solves Eq. (decod_paper) like :func:`common.decoding.decoder.decode`
(same deductions, components and solvers) but keeps what it learnt between calls:
component solutions are cached by content, and ``decode_with(candidate)`` re-solves
only the components the candidate touches (the values the set's deductions fixed
enter as exact observations), seeding Clarabel with the cones binding in the set's own
solution and for the other candidates tried on the same set (cones found binding for
earlier sets are not kept: a larger seed makes every solve slower).
``changed_cells(candidate)`` names the cells where such a decode may differ from the
set's own; the encoder's pruning bound (:mod:`sensor.encoder`) rests on it.
Units: map values (and the estimate) in [0, 1], as in :mod:`common.decoding.decoder`.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from common.constraints import Abstraction, ConstraintSet
from common.decoding.decoder import STATUS_RANK, DecodeResult, Warm, solve_table
from common.decoding.deduce import Table, concat, one_table, table
from common.uncertainty import bound_from_interval, member_bounds, observe, tighten

__all__ = ["IncrementalDecoder"]


class IncrementalDecoder:
    """A growing constraint set with cached component solutions (the encoder's use).

    ``decode_with(candidate)`` decodes the set plus one candidate abstraction without
    adding it; components whose QP the candidate does not change come from the cache.
    """

    def __init__(self, n_cells: int) -> None:
        self._cs = ConstraintSet(n_cells)
        self._parts: list[Table] = []
        self._table: Table | None = None
        self._cache: dict[bytes, tuple] = {}
        self._result: DecodeResult | None = None
        self._warm: Warm | None = None
        self._siblings = np.zeros(0, dtype=bool)  # cones binding for a candidate, by table row
        self._lower = np.zeros(n_cells)  # Eq. (x_bounds) of what was added, before observations
        self._upper = np.ones(n_cells)
        self._h: np.ndarray | None = None  # uncertainty_bound(), until the set changes

    @property
    def exact(self) -> np.ndarray:
        """The exactly observed value of every cell, NaN elsewhere (read-only view)."""
        view = self._cs.exact.view()
        view.flags.writeable = False
        return view

    @property
    def n_abstractions(self) -> int:
        """How many abstractions were added so far."""
        return len(self._cs.abstractions)

    def added_since(self, k: int) -> list[Abstraction]:
        """The abstractions added after the first ``k``, in the order they were added."""
        return self._cs.abstractions[k:]

    @property
    def constraint_set(self) -> ConstraintSet:
        """A copy of what was added so far."""
        return self._cs.copy()

    def add(self, abstraction: Abstraction) -> None:
        self._cs.add(abstraction)
        self._parts.append(one_table(abstraction, len(self._parts)))
        tighten(self._lower, self._upper, abstraction)
        self._table = None
        self._result = None
        self._h = None

    def observe_exact(self, cells: np.ndarray, values: np.ndarray) -> None:
        self._cs.observe_exact(cells, values)
        self._result = None
        self._h = None

    def decode(self) -> DecodeResult:
        if self._result is None:
            self._siblings = np.zeros(0, dtype=bool)  # the set changed: forget the siblings
            self._result, self._warm = solve_table(self._base(), self._cs.exact, self._cache,
                                                   self._warm)
        return self._result

    def decode_with(self, candidate: Abstraction) -> DecodeResult:
        """Decode of the set with ``candidate`` added; the decoder itself is not changed."""
        probe = ConstraintSet(self._cs.n_cells)
        probe.add(candidate)  # validates the cells
        self.decode()
        w, base = self._warm, self._base()
        cand = one_table(candidate, len(self._parts))
        if w is None or w.infeasible:
            return solve_table(concat([base, cand]), self._cs.exact, self._cache, w)[0]
        # only the components the candidate touches change; the values the deductions
        # fixed are implied by the set, so they enter as exact observations
        touched, part = self._touched_part(candidate.cells)
        if self._siblings.size != base.n_groups:
            self._siblings = np.zeros(base.n_groups, dtype=bool)
        seed = replace(w, cone_active=w.cone_active | self._siblings)
        res, learnt = solve_table(concat([part, cand]), w.fixed, self._cache, seed)
        self._siblings |= learnt.cone_active[: base.n_groups]
        xhat = w.x.copy()
        cells = np.unique(np.concatenate([part.cells, cand.cells]))
        xhat[cells] = res.xhat[cells]
        worst = res.status
        for k, st in enumerate(w.comp_status):
            if k not in touched:
                worst = max(worst, st, key=STATUS_RANK.__getitem__)
        return DecodeResult(
            xhat,
            worst,
            len(w.comp_status) - touched.size + res.n_components,
            res.n_solver_calls,
            res.n_fast_path,
            res.messages,
            n_newton=res.n_newton,
            n_cached=res.n_cached,
        )

    def changed_cells(self, candidate: Abstraction) -> np.ndarray:
        """Flat cells outside which ``decode_with(candidate).xhat`` and
        ``uncertainty_bound_with(candidate)`` equal ``decode().xhat`` and
        ``uncertainty_bound()`` bit for bit (the encoder's pruning bound relies on it)."""
        self.decode()
        w = self._warm
        if w is None or w.infeasible:
            return np.arange(self._cs.n_cells)
        return np.union1d(self._touched_part(candidate.cells)[1].cells, candidate.cells)

    def _touched_part(self, cells: np.ndarray) -> tuple[np.ndarray, Table]:
        """The components ``cells`` touch, and the groups of the set that lie in them."""
        w, base = self._warm, self._base()
        touched = np.unique(w.comp[cells])
        touched = touched[touched >= 0]
        keep = np.zeros(base.n_groups, dtype=bool)
        keep[base.gid[np.isin(w.comp[base.cells], touched)]] = True
        e = keep[base.gid]
        return touched, replace(base, cells=base.cells[e], gid=base.gid[e])

    def uncertainty_bound(self) -> np.ndarray:
        """Eq. (bounds) of the set, as :func:`common.uncertainty.uncertainty_bound`."""
        return bound_from_interval(*self.uncertainty_interval())

    def uncertainty_interval(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lower, upper)`` of Eq. (x_bounds) over the set, exact observations applied
        (as :func:`common.uncertainty.uncertainty_interval`); new arrays."""
        return observe(self._lower, self._upper, self._cs.exact)

    def uncertainty_bound_with(self, candidate: Abstraction) -> np.ndarray:
        """Eq. (bounds) of the set with ``candidate`` added (nothing is changed); a new array.

        Every step is per cell, so only the candidate's cells differ from the set's own
        bound: they are recomputed (observations, the candidate's bounds, observations
        again, as over the whole map), the rest copied from it.
        """
        if self._h is None:
            self._h = self.uncertainty_bound()
        h = self._h.copy()
        cells, lo, hi = member_bounds(candidate)  # distinct cells (an Abstraction's rule)
        exact = self._cs.exact[cells]
        lower, upper = observe(self._lower[cells], self._upper[cells], exact)
        lower, upper = observe(np.maximum(lower, lo), np.minimum(upper, hi), exact)
        h[cells] = bound_from_interval(lower, upper)
        return h

    def _base(self) -> Table:
        if self._table is None:
            self._table = concat(self._parts) if self._parts else table([])
        return self._table

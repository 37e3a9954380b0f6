"""The Sensor's encoder, Eq. (encoder): ``theta*_t = argmin_theta J_t(theta)`` over the codebook.

Each candidate is quantised exactly as the Actor will receive it and decoded on the
Sensor's own constraint set ``C_t^s`` (its prediction of the Actor's decoder), and scored
by ``J = beta D + (1 - beta) H + lambda(theta)``, Eq. (encoder_a) with D and H of
Eq. (encoder_b) (:meth:`Encoder.choose`). Ties go to the smallest theta. Pruning by a lower
bound is exact: the choice is the exhaustive search's (``docs/design.md``, "Encoder").
Map values in [0, 1]; J is dimensionless.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from common.codebook import Codebook
from common.codec import PayloadFormat, SensorMessage, encode_message, to_abstraction
from common.compression import compress
from common.constraints import Abstraction
from common.decoding import IncrementalDecoder
from common.grid import Cell, window_indices
from common.params import Params

#: Relative rounding margin of the pruning bound (the sums are reordered, ~1e-13 apart).
PRUNE_RTOL = 1e-9


@dataclass(frozen=True)
class EncoderChoice:
    """The selected abstraction theta*_t, its payload, the score J of each candidate
    decoded (every candidate unless pruned; ``pruned`` lists the others) and the lower
    bound on J of every candidate (``bounds``, the pruning bound of :meth:`Encoder.choose`)."""

    theta: int
    message: SensorMessage
    abstraction: Abstraction
    payload: bytes
    body_bits: int
    scores: dict[int, float]
    pruned: tuple[int, ...] = ()
    bounds: dict[int, float] | None = None


class _Candidate(NamedTuple):
    """One template's candidate in :meth:`Encoder.choose`, with its pruning bound."""

    bound: float
    rank: int  # position of theta in the codebook order (ties)
    theta: int
    message: SensorMessage
    abstraction: Abstraction
    H: float


class Encoder:
    """One Sensor's encoder and its own constraint set C_t^s."""

    def __init__(
        self,
        *,
        sensor_id: int,
        params: Params,
        codebook: Codebook,
        fmt: PayloadFormat,
        map_shape: tuple[int, int],
        thetas: tuple[int, ...] | None = None,
        prune: bool = True,
    ) -> None:
        self.sensor_id = sensor_id
        self.params = params
        self.codebook = codebook
        self.fmt = fmt
        self.map_shape = map_shape
        self.thetas = tuple(thetas) if thetas else tuple(codebook.thetas)
        self.prune = prune
        n = map_shape[0] * map_shape[1]
        self.decoder = IncrementalDecoder(n)
        self.observed = np.full(n, np.nan)  # x~: the Sensor's full-resolution observations

    def observe(self, center: Cell, window_values: np.ndarray) -> None:
        """Record the Sensor's own full-resolution view (x~)."""
        idx = window_indices(center, self.codebook.window, self.map_shape)
        keep = idx >= 0
        self.observed[idx[keep]] = np.asarray(window_values, dtype=float)[keep]

    def candidate(self, theta: int, center: Cell, window_values: np.ndarray, t: int):
        """The message for ``theta`` and the abstraction the Actor will decode from it."""
        o, V = compress(window_values, self.codebook.template(theta))
        msg = SensorMessage(
            sensor_id=self.sensor_id,
            t=t,
            position=center,
            theta=theta,
            mean=self.fmt.mean_quantiser.decode(self.fmt.mean_quantiser.encode(o)),
            variance=(
                self.fmt.var_quantiser.decode(self.fmt.var_quantiser.encode(V))
                if self.fmt.transmit_variance
                else None
            ),
        )
        return msg, to_abstraction(msg, self.codebook, self.fmt, self.map_shape)

    def choose(
        self, center: Cell, window_values: np.ndarray, weights: np.ndarray, t: int
    ) -> EncoderChoice:
        """Eq. (encoder): theta*_t = argmin_theta J_t(theta); does not change the state.

        For every template ``theta`` the window is compressed, put through the codec's
        quantisers, added to the Sensor's own ``C_t^s`` and decoded (the paper: "the
        estimation vector is computed using Eq. (decod_paper) with the constraint set
        C_t^s"), and scored::

            J(theta) = beta D + (1 - beta) H + lambda(theta),
            D = || W o (x~ - xhat(theta_{0:t})) ||^2   over the cells the Sensor has observed,
            H = || W o h(theta_{0:t}) ||^2             over all cells,
            lambda(theta) = lambda_per_cell * k^theta,

        ``x~`` being the Sensor's full-resolution observations so far (elsewhere it has
        nothing to compare with). Ties go to the smallest theta (the first of ``thetas``).

        Pruning (``prune``, exact): ``H`` needs no decode
        (:meth:`~common.decoding.IncrementalDecoder.uncertainty_bound_with`), and
        a candidate changes ``xhat`` only on the cells
        :meth:`~common.decoding.IncrementalDecoder.changed_cells` names, so
        ``lambda(theta) + beta D_out + (1 - beta) H(theta)``, ``D_out`` summed over the other
        cells with the set's own decode, is a lower bound of ``J(theta)``. Candidates are
        decoded best bound first (ties by theta's rank); once a bound exceeds the best J so
        far by more than ``PRUNE_RTOL`` (relative), it and every later one cannot win, not
        even a tie, and are not decoded. ``prune=False`` decodes every candidate
        (``EncoderChoice.scores`` then holds all of them).
        """
        w = np.asarray(weights, dtype=float).reshape(-1)
        seen = ~np.isnan(self.observed)
        cands = self._bounded_candidates(center, window_values, w, seen, t)
        # best bound first, with or without pruning: the decodes a pruned search makes are
        # then a prefix of the exhaustive one's, so even the rounding of J is the same
        cands.sort(key=lambda c: (c.bound, c.rank))
        chosen, scores, pruned = self._search(cands, w, seen)
        return EncoderChoice(
            theta=chosen.theta,
            message=chosen.message,
            abstraction=chosen.abstraction,
            payload=encode_message(chosen.message, self.codebook, self.fmt),
            body_bits=self.fmt.body_bits(chosen.abstraction.k),
            scores=scores,
            pruned=tuple(sorted(pruned)),
            bounds={c.theta: c.bound for c in cands},
        )

    def _bounded_candidates(
        self, center: Cell, window_values: np.ndarray, w: np.ndarray, seen: np.ndarray, t: int
    ) -> list[_Candidate]:
        """Every template's candidate with ``H`` of Eq. (encoder_b) and the pruning bound
        ``lambda(theta) + beta D_out + (1 - beta) H(theta)`` of :meth:`choose` (``w``: the
        flat weights, ``seen``: the cells the Sensor has observed), in ``thetas`` order."""
        p = self.params
        rank = {theta: i for i, theta in enumerate(self.thetas)}  # ties: the first theta
        base = np.zeros_like(w)
        base[seen] = self._d_terms(w, seen, self.decoder.decode().xhat)  # the set's own D
        outside: dict[bytes, np.ndarray] = {}  # cells -> mask off changed_cells (same for most)
        cands: list[_Candidate] = []
        for theta in self.thetas:
            msg, ab = self.candidate(theta, center, window_values, t)
            H = float(np.sum((w * self.decoder.uncertainty_bound_with(ab)) ** 2))
            key = ab.cells.tobytes()
            if key not in outside:
                outside[key] = np.ones(w.size, dtype=bool)
                outside[key][self.decoder.changed_cells(ab)] = False
            bound = p.beta * float(np.sum(base[outside[key]])) + (1.0 - p.beta) * H + p.lam(ab.k)
            cands.append(_Candidate(bound, rank[theta], theta, msg, ab, H))
        return cands

    def _search(
        self, cands: list[_Candidate], w: np.ndarray, seen: np.ndarray
    ) -> tuple[_Candidate, dict[int, float], list[int]]:
        """Decode the candidates in the order given and score them, ``J_t(theta)`` of
        Eq. (encoder_a); with ``prune``, stop decoding once a bound exceeds the best ``J``
        so far by more than ``PRUNE_RTOL`` (:meth:`choose`). Returns the winner (ties by
        rank), the scores and the thetas left undecoded."""
        p = self.params
        best: tuple[float, _Candidate] | None = None
        scores: dict[int, float] = {}
        pruned: list[int] = []
        for c in cands:
            if self.prune and best is not None and (
                c.bound > best[0] + PRUNE_RTOL * max(1.0, abs(best[0]))
            ):
                pruned.append(c.theta)  # and so is every later one (bounds only grow)
                continue
            xhat = self.decoder.decode_with(c.abstraction).xhat
            D = float(np.sum(self._d_terms(w, seen, xhat)))
            score = p.beta * D + (1.0 - p.beta) * c.H + p.lam(c.abstraction.k)  # J_t(theta)
            scores[c.theta] = score
            if best is None or (score, c.rank) < (best[0], best[1].rank):
                best = (score, c)
        assert best is not None
        return best[1], scores, pruned

    def _d_terms(self, w: np.ndarray, seen: np.ndarray, xhat: np.ndarray) -> np.ndarray:
        """The per-cell terms of D over the observed cells ``seen`` (:meth:`choose`)."""
        return (w[seen] * (self.observed[seen] - xhat[seen])) ** 2

    def commit(self, abstraction: Abstraction) -> None:
        """Add the sent abstraction to C_t^s (what the Actor now also has from this Sensor)."""
        self.decoder.add(abstraction)

    def uncertainty(self) -> np.ndarray:
        """h from the Sensor's own constraint set (single-Sensor own action selection)."""
        return self.decoder.uncertainty_bound()

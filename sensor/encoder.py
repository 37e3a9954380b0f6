"""The Sensor's encoder: exhaustive search over the codebook, Eq. (encoder).

For every template ``theta`` the Sensor compresses its current 7 x 7 window,
puts the values through the codec's quantisers exactly as the Actor will
receive them, adds the candidate to its *own* constraint set ``C_t^s`` and
predicts the Actor's decoder on it (the paper: "the estimation vector is
computed using (decod_paper) with the constraint set C_t^s"). It then scores

    J(theta) = beta D + (1 - beta) H + lambda(theta),
    D = || W o (x~ - xhat(theta_{0:t})) ||^2   over the cells the Sensor has observed,
    H = || W o h(theta_{0:t}) ||^2             over all cells,
    lambda(theta) = lambda_per_cell * k^theta,

and picks the smallest J, ties broken by the smallest theta. ``x~`` is the
Sensor's full-resolution observations so far; D is summed over the cells
where ``x~`` is defined (elsewhere the Sensor has nothing to compare with).
Units: map values in [0, 1]; J is dimensionless.

Pruning (exact, on by default)
------------------------------
A candidate changes ``xhat`` and ``h`` only on the cells
:meth:`~common.decoder_incremental.IncrementalDecoder.changed_cells` names;
elsewhere both equal the set's own decode bit for bit. So
``J(theta) >= lambda(theta) + beta D_out + (1 - beta) H_out``, the sums taken over
the other cells with the set's own decode. Candidates are tried in increasing
``lambda``; one whose bound exceeds the best J so far by more than a rounding
margin (``PRUNE_RTOL``) cannot win, not even a tie, and is not decoded. The choice
(theta, payload) is the exhaustive search's; ``prune=False`` scores every
candidate (``EncoderChoice.scores`` then holds all of them).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.codebook import Codebook
from common.codec import PayloadFormat, SensorMessage, encode_message, to_abstraction
from common.compression import compress
from common.constraints import Abstraction
from common.decoder_incremental import IncrementalDecoder
from common.grid import Cell, window_indices
from common.params import Params

#: Relative rounding margin of the pruning bound (the sums are reordered, ~1e-13 apart).
PRUNE_RTOL = 1e-9


@dataclass(frozen=True)
class EncoderChoice:
    """The selected abstraction theta*_t, its payload and the score J of each candidate
    decoded (every candidate unless pruned; ``pruned`` lists the others)."""

    theta: int
    message: SensorMessage
    abstraction: Abstraction
    payload: bytes
    body_bits: int
    scores: dict[int, float]
    pruned: tuple[int, ...] = ()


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
        """Eq. (encoder): theta*_t = argmin_theta J_t(theta); does not change the state."""
        w = np.asarray(weights, dtype=float).reshape(-1)
        seen = ~np.isnan(self.observed)
        p = self.params
        rank = {theta: i for i, theta in enumerate(self.thetas)}  # ties: the first theta
        order = sorted(self.thetas, key=lambda th: (p.lam(self.codebook.template(th).k),
                                                    rank[th]))
        base = self._base_terms(w, seen) if self.prune else None
        outside: dict[bytes, np.ndarray] = {}  # cells -> mask off changed_cells (same for most)
        best: tuple[float, int, SensorMessage, Abstraction] | None = None
        scores: dict[int, float] = {}
        pruned: list[int] = []
        for theta in order:
            msg, ab = self.candidate(theta, center, window_values, t)
            if best is not None and base is not None:
                key = ab.cells.tobytes()
                if key not in outside:
                    outside[key] = np.ones(w.size, dtype=bool)
                    outside[key][self.decoder.changed_cells(ab)] = False
                bound = self._lower_bound(base, outside[key], ab.k)
                if bound > best[0] + PRUNE_RTOL * max(1.0, abs(best[0])):
                    pruned.append(theta)
                    continue
            xhat = self.decoder.decode_with(ab).xhat
            h = self.decoder.uncertainty_bound_with(ab)
            D = float(np.sum((w[seen] * (self.observed[seen] - xhat[seen])) ** 2))
            H = float(np.sum((w * h) ** 2))
            score = p.beta * D + (1.0 - p.beta) * H + p.lam(ab.k)  # J_t(theta)
            scores[theta] = score
            if best is None or (score, rank[theta]) < (best[0], rank[best[1]]):
                best = (score, theta, msg, ab)
        assert best is not None
        _, theta, msg, ab = best
        return EncoderChoice(
            theta=theta,
            message=msg,
            abstraction=ab,
            payload=encode_message(msg, self.codebook, self.fmt),
            body_bits=self.fmt.body_bits(ab.k),
            scores=scores,
            pruned=tuple(sorted(pruned)),
        )

    def _base_terms(self, w: np.ndarray, seen: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-cell D and H terms of the set's own decode (no candidate), shape (N,) each."""
        xhat = self.decoder.decode().xhat
        d = np.zeros_like(w)
        d[seen] = (w[seen] * (self.observed[seen] - xhat[seen])) ** 2
        return d, (w * self.decoder.uncertainty_bound()) ** 2

    def _lower_bound(self, base: tuple[np.ndarray, np.ndarray], out: np.ndarray, k: int) -> float:
        """``lambda + beta D_out + (1 - beta) H_out`` over the cells ``out`` a candidate of
        ``k`` compressed cells leaves unchanged: no lower J is possible for it."""
        d, h = base
        p = self.params
        return p.beta * float(np.sum(d[out])) + (1.0 - p.beta) * float(np.sum(h[out])) + p.lam(k)

    def commit(self, abstraction: Abstraction) -> None:
        """Add the sent abstraction to C_t^s (what the Actor now also has from this Sensor)."""
        self.decoder.add(abstraction)

    def uncertainty(self) -> np.ndarray:
        """h from the Sensor's own constraint set (single-Sensor own action selection)."""
        return self.decoder.uncertainty_bound()

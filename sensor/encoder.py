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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.codebook import Codebook
from common.codec import PayloadFormat, SensorMessage, encode_message, to_abstraction
from common.compression import compress
from common.constraints import Abstraction
from common.decoder import IncrementalDecoder
from common.grid import Cell, window_indices
from common.params import Params


@dataclass(frozen=True)
class EncoderChoice:
    """The selected abstraction theta*_t, its payload and the score of every candidate."""

    theta: int
    message: SensorMessage
    abstraction: Abstraction
    payload: bytes
    body_bits: int
    scores: dict[int, float]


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
    ) -> None:
        self.sensor_id = sensor_id
        self.params = params
        self.codebook = codebook
        self.fmt = fmt
        self.map_shape = map_shape
        self.thetas = tuple(thetas) if thetas else tuple(codebook.thetas)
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
        best: tuple[SensorMessage, Abstraction] | None = None
        best_J = np.inf
        scores: dict[int, float] = {}
        for theta in self.thetas:
            msg, ab = self.candidate(theta, center, window_values, t)
            xhat = self.decoder.decode_with(ab).xhat
            h = self.decoder.uncertainty_bound_with(ab)
            D = float(np.sum((w[seen] * (self.observed[seen] - xhat[seen])) ** 2))
            H = float(np.sum((w * h) ** 2))
            score = p.beta * D + (1.0 - p.beta) * H + p.lam(ab.k)  # J_t(theta)
            scores[theta] = score
            if best is None or score < best_J:
                best, best_J = (msg, ab), score
        assert best is not None
        msg, ab = best
        theta = msg.theta
        payload = encode_message(msg, self.codebook, self.fmt)
        return EncoderChoice(
            theta=theta,
            message=msg,
            abstraction=ab,
            payload=payload,
            body_bits=self.fmt.body_bits(ab.k),
            scores=scores,
        )

    def commit(self, abstraction: Abstraction) -> None:
        """Add the sent abstraction to C_t^s (what the Actor now also has from this Sensor)."""
        self.decoder.add(abstraction)

    def uncertainty(self) -> np.ndarray:
        """h from the Sensor's own constraint set (single-Sensor own action selection)."""
        return self.decoder.uncertainty_bound()

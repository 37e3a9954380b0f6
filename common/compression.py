"""Compression of a sensed window with a template, placement on the map, uniform quantisers.

:func:`compress` is ``o = A^theta x`` and the compression variance of Eq. (variance) on the
window; :func:`place` puts a template on the map at a sender's position (the layout of
:class:`common.constraints.Abstraction`); :class:`Quantiser` is the codec's uniform
quantiser. Map values in [0, 1], variances in [0, 1/4].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.codebook import Codebook, Template
from common.errors import TdeError
from common.grid import Cell, window_fits, window_indices

_EPS = float(np.finfo(np.float64).eps)


class CompressionError(TdeError, ValueError):
    """Bad input to compression or placement (wrong window shape, window off the map, ...)."""


def compress(window_values: np.ndarray, template: Template) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (variance): ``(o, V)`` of the window under ``template``, each of shape ``(k,)``.

    ``window_values``: the window's traversability in [0, 1], shape
    ``(height*width,)`` window-local row-major (a ``(height, width)`` array is
    accepted too). ``o = A^theta x`` (map units) and
    ``V_i = sum_j A_ij (x_j - o_i)^2 = (1/N_i) sum_{j in i} (x_j - o_i)^2`` (units^2). For
    ``x in [0, 1]`` every ``o_i`` lies in [0, 1] and every ``V_i`` in [0, 1/4] (a spread of
    values in [0, 1] about their mean is at most 1/4).
    """
    x = _window_vector(window_values, template)
    xs = x[template.members]
    g = template.member_group
    sizes = template.sizes
    o = np.bincount(g, weights=xs, minlength=template.k) / sizes
    V = np.bincount(g, weights=(xs - o[g]) ** 2, minlength=template.k) / sizes
    return o, V


def compress_all(
    window_values: np.ndarray, codebook: Codebook
) -> list[tuple[np.ndarray, np.ndarray]]:
    """``compress`` with every template; element ``theta - 1`` belongs to theta."""
    return [compress(window_values, t) for t in codebook.templates]


def _window_vector(window_values: np.ndarray, template: Template) -> np.ndarray:
    x = np.asarray(window_values, dtype=np.float64)
    n = template.height * template.width
    if x.shape not in ((n,), (template.height, template.width)):
        raise CompressionError(
            f"template {template.name!r}: window values must have shape ({n},) or "
            f"({template.height}, {template.width}), got {x.shape}"
        )
    x = x.reshape(-1)
    lo, hi = x.min(), x.max()
    if not (lo >= 0.0 and hi <= 1.0):  # also rejects NaN
        raise CompressionError(
            f"template {template.name!r}: window values must lie in [0, 1], "
            f"found range [{lo:.4g}, {hi:.4g}]"
        )
    return x


def place(
    template: Template, center: Cell, map_shape: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """``(cells, group)``: flat map index of every member and its compressed-cell id (0..k-1).

    The window is centred on ``center`` (row, col); members are in group order
    (``template.members``). CompressionError (a ValueError) when the window does
    not fit on the ``(height, width)`` map (:func:`common.grid.window_fits`).
    """
    if not window_fits(center, template.window, map_shape):
        raise CompressionError(
            f"template {template.name!r}: the {template.height}x{template.width} window centred"
            f" on {tuple(center)} does not fit on the {map_shape[0]}x{map_shape[1]} map"
        )
    flat = window_indices(center, template.window, map_shape)
    return flat[template.members], template.member_group.copy()


@dataclass(frozen=True)
class Quantiser:
    """Uniform quantiser, ``2**bits`` levels on ``[0, upper]``: code c stands for ``c * step``.

    Round to nearest, clamp; a decoded value is within ``tolerance`` (half a step) of any
    value in ``[0, upper]`` that was encoded.
    """

    bits: int
    upper: float

    def __post_init__(self) -> None:
        if (
            isinstance(self.bits, bool)
            or not isinstance(self.bits, int)
            or not 1 <= self.bits <= 32
        ):
            raise CompressionError(
                f"Quantiser.bits must be an integer in [1, 32], got {self.bits!r}"
            )
        if not (isinstance(self.upper, int | float) and 0.0 < self.upper < float("inf")):
            raise CompressionError(f"Quantiser.upper must be a positive number, got {self.upper!r}")

    @property
    def levels(self) -> int:
        """2**bits."""
        return 1 << self.bits

    @property
    def step(self) -> float:
        """Quantisation step ``upper / (2**bits - 1)``, in value units."""
        return self.upper / (self.levels - 1)

    @property
    def tolerance(self) -> float:
        """Half a step, times (1 + 1e-9), plus ``4 eps upper``, so float rounding never breaks it.

        The absolute term matters only for wide codes (> ~24 bits), where the
        rounding error of ``value / step`` is no longer small next to 1e-9 of a step.
        """
        return 0.5 * self.step * (1.0 + 1e-9) + 4.0 * _EPS * self.upper

    def encode(self, values: np.ndarray) -> np.ndarray:
        """Codes (uint64) of ``values``: clamp to [0, upper], round to the nearest level."""
        v = np.asarray(values, dtype=np.float64)
        if not np.all(np.isfinite(v)):
            raise CompressionError("Quantiser.encode: values must be finite (found NaN or inf)")
        return np.rint(np.clip(v, 0.0, self.upper) / self.step).astype(np.uint64)

    def decode(self, codes: np.ndarray) -> np.ndarray:
        """Values ``code * step`` (float64) of codes in ``0 .. 2**bits - 1``."""
        c = np.asarray(codes)
        if c.size and (c.min() < 0 or c.max() >= self.levels):
            raise CompressionError(f"Quantiser.decode: codes must lie in 0..{self.levels - 1}")
        return np.minimum(c.astype(np.float64) * self.step, self.upper)


__all__ = ["CompressionError", "Quantiser", "compress", "compress_all", "place"]

"""Bit-exact codec of an abstraction triplet ``(o, V, theta)`` and position, Eq. (bit_abstr).

A payload is an 8-byte header (version, sensor id, round, row, col; counted apart from the
paper's bits) and a body of exactly ``n_a + k n_m`` bits (``n_a + k n_m / 2`` without the
variance), n^theta of Eq. (bit_abstr), zero-padded to whole bytes; the layout is in
:func:`encode_message`. :func:`decode_message` treats its bytes as untrusted: any fault
raises :class:`CodecError`, never another exception.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from common.codebook import Codebook, CodebookError
from common.compression import Quantiser, place
from common.constraints import Abstraction
from common.errors import TdeError, is_int
from common.grid import Cell, window_fits
from common.params import Params


class CodecError(TdeError, ValueError):
    """A payload cannot be encoded or decoded; the message says which field is wrong."""


FORMAT_VERSION = 1
_HEADER = struct.Struct(">BBHHH")
HEADER_BYTES: int = _HEADER.size  # 8


@dataclass(frozen=True)
class PayloadFormat:
    """Eq. (bit_abstr): ``n_m`` bits per compressed cell (mean + variance), ``n_a`` for theta."""

    n_m: int = 24
    n_a: int = 4
    transmit_variance: bool = True

    def __post_init__(self) -> None:
        for name, lo, hi in (("n_m", 2, 64), ("n_a", 1, 16)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise CodecError(
                    f"PayloadFormat.{name} must be an integer in [{lo}, {hi}], got {v!r}"
                )
        if self.n_m % 2:
            raise CodecError(f"PayloadFormat.n_m must be even (mean and variance), got {self.n_m}")
        if not isinstance(self.transmit_variance, bool):
            raise CodecError("PayloadFormat.transmit_variance must be true or false")

    @classmethod
    def from_params(cls, params: Params) -> PayloadFormat:
        return cls(n_m=params.n_m, n_a=params.n_a, transmit_variance=params.transmit_variance)

    @property
    def bits_per_value(self) -> int:
        """n_m / 2 bits for each mean and each variance."""
        return self.n_m // 2

    def body_bits(self, k: int) -> int:
        """Eq. (bit_abstr): n^theta = n_a + k n_m (n_m / 2 a cell without the variance), in bits."""
        per_cell = self.n_m if self.transmit_variance else self.bits_per_value
        return self.n_a + k * per_cell

    def payload_bytes(self, k: int) -> int:
        """Whole payload length in bytes: ``HEADER_BYTES + ceil(body_bits(k) / 8)``."""
        return HEADER_BYTES + math.ceil(self.body_bits(k) / 8)

    @cached_property
    def mean_quantiser(self) -> Quantiser:
        """Means on [0, 1] with n_m / 2 bits."""
        return Quantiser(self.bits_per_value, 1.0)

    @cached_property
    def var_quantiser(self) -> Quantiser:
        """Variances on [0, 1/4] with n_m / 2 bits."""
        return Quantiser(self.bits_per_value, 0.25)

    def check_codebook(self, codebook: Codebook) -> None:
        """CodebookError unless every theta - 1 of ``codebook`` fits in n_a bits (K <= 2**n_a)."""
        if len(codebook) > (1 << self.n_a):
            raise CodebookError(
                f"{codebook.source}: {len(codebook)} templates, but n_a = {self.n_a} bits "
                f"address only {1 << self.n_a}"
            )


def check_codebook_fits(params: Params, codebook: Codebook) -> None:
    """CodebookError unless ``codebook`` suits the mission's ``params``: its templates
    cover the Sensor's ``sensor_view x sensor_view`` window and its K templates fit in
    n_a bits. Checked before a run starts; otherwise every Sensor fails every round."""
    side = params.sensor_view
    if codebook.window != (side, side):
        raise CodebookError(
            f"{codebook.source}: templates are {codebook.window[0]}x{codebook.window[1]}, "
            f"but sensor_view = {side}"
        )
    PayloadFormat.from_params(params).check_codebook(codebook)


@dataclass(frozen=True, eq=False)
class SensorMessage:
    """One Sensor transmission: who, when, where (row, col), theta (1-based), o and V (or None)."""

    sensor_id: int
    t: int
    position: Cell
    theta: int
    mean: np.ndarray
    variance: np.ndarray | None


# -- bit packing ----------------------------------------------------------------


def _to_bits(values: np.ndarray, width: int) -> np.ndarray:
    """MSB-first bits (uint8 0/1) of each value in ``width`` bits, concatenated."""
    shifts = np.arange(width - 1, -1, -1, dtype=np.uint64)
    return ((values.astype(np.uint64)[:, None] >> shifts) & np.uint64(1)).astype(np.uint8).ravel()


def _from_bits(bits: np.ndarray, width: int) -> np.ndarray:
    """Inverse of :func:`_to_bits`: uint64 values from ``width``-bit MSB-first groups."""
    weights = np.uint64(1) << np.arange(width - 1, -1, -1, dtype=np.uint64)
    return (bits.reshape(-1, width).astype(np.uint64) * weights).sum(axis=1, dtype=np.uint64)


# -- encode ---------------------------------------------------------------------


def encode_message(msg: SensorMessage, codebook: Codebook, fmt: PayloadFormat) -> bytes:
    """Payload bytes of ``msg``; quantises mean and variance.

    ``msg.variance`` is required when ``fmt.transmit_variance`` and ignored
    otherwise. CodecError names the field that cannot be encoded. Header, big-endian
    (``HEADER_BYTES`` = 8)::

        byte 0     format version, u8 (= FORMAT_VERSION = 1)
        byte 1     sensor id, u8
        bytes 2-3  time step t, u16
        bytes 4-5  position row, u16
        bytes 6-7  position col, u16

    Body, a bit string written most significant bit first (bit 7 of each byte first),
    ``b = n_m / 2`` bits per value::

        n_a bits   theta - 1 (theta is 1-based, so theta = 1 is all zeros)
        per compressed cell i = 0 .. k-1, in group order:
          b bits   mean code   round(o_i / step_m), step_m = 1 / (2**b - 1)   (o_i on [0, 1])
          b bits   variance code round(V_i / step_v), step_v = (1/4) / (2**b - 1)
                   (V_i on [0, 1/4]; left out when the variance is not transmitted)
        zero bits  padding to a whole byte, only at the very end

    so a payload is exactly ``HEADER_BYTES + ceil(body_bits(k) / 8)`` bytes. Values are
    clamped to their range and rounded to the nearest level; the decoded value is within
    half a step (``Quantiser.tolerance``) of the sent one.
    """
    fmt.check_codebook(codebook)
    header = _pack_header(msg)
    if not is_int(msg.theta, numpy=True) or msg.theta not in codebook.thetas:
        raise CodecError(f"theta={msg.theta!r} is not in the codebook (1..{len(codebook)})")
    k = codebook.template(msg.theta).k
    fields = [_values(msg.mean, k, "mean", fmt.mean_quantiser)]
    if fmt.transmit_variance:
        if msg.variance is None:
            raise CodecError("variance is None but the format transmits the variance")
        fields.append(_values(msg.variance, k, "variance", fmt.var_quantiser))
    codes = np.stack(fields, axis=1).ravel()  # mean_0, var_0, mean_1, var_1, ...
    bits = np.concatenate(
        [_to_bits(np.array([msg.theta - 1]), fmt.n_a), _to_bits(codes, fmt.bits_per_value)]
    )
    return header + np.packbits(bits).tobytes()


def _pack_header(msg: SensorMessage) -> bytes:
    try:
        row, col = msg.position
    except (TypeError, ValueError):
        raise CodecError(f"position must be (row, col), got {msg.position!r}") from None
    for name, value, hi in (
        ("sensor_id", msg.sensor_id, 0xFF),
        ("t", msg.t, 0xFFFF),
        ("position row", row, 0xFFFF),
        ("position col", col, 0xFFFF),
    ):
        if not is_int(value, numpy=True) or not 0 <= value <= hi:
            raise CodecError(f"{name} must be an integer in [0, {hi}], got {value!r}")
    return _HEADER.pack(FORMAT_VERSION, int(msg.sensor_id), int(msg.t), int(row), int(col))


def _values(values: np.ndarray | None, k: int, name: str, quantiser: Quantiser) -> np.ndarray:
    v = np.asarray(values, dtype=np.float64) if values is not None else None
    if v is None or v.shape != (k,):
        shape = None if v is None else v.shape
        raise CodecError(f"{name} must have shape ({k},) for this template, got {shape}")
    if not np.all(np.isfinite(v)):
        raise CodecError(f"{name} has NaN or infinite values")
    return quantiser.encode(v)


# -- decode ---------------------------------------------------------------------


def decode_message(
    data: bytes, codebook: Codebook, fmt: PayloadFormat, map_shape: tuple[int, int]
) -> SensorMessage:
    """Parse untrusted payload bytes into a dequantised :class:`SensorMessage`.

    Raises CodecError, never another exception, for every fault of the bytes: truncated,
    extra bytes, non-zero padding, unknown version, theta not in the codebook, a position
    off the map or whose window does not fit. ``map_shape`` (rows, cols) is the shared
    map, on which the sender's window must fit.
    """
    fmt.check_codebook(codebook)
    if not isinstance(data, bytes | bytearray | memoryview):
        raise CodecError(f"payload must be bytes, got {type(data).__name__}")
    data = bytes(data)
    if len(data) < HEADER_BYTES:
        raise CodecError(
            f"truncated payload: {len(data)} bytes, the header alone is {HEADER_BYTES}"
        )
    version, sensor_id, t, row, col = _HEADER.unpack_from(data)
    if version != FORMAT_VERSION:
        raise CodecError(f"unknown format version {version} (this codec reads {FORMAT_VERSION})")
    _check_position((row, col), codebook, map_shape)
    bits = np.unpackbits(np.frombuffer(data, dtype=np.uint8, offset=HEADER_BYTES))
    if bits.size < fmt.n_a:
        raise CodecError(f"truncated payload: {len(data)} bytes, no room for theta")
    theta = int(_from_bits(bits[: fmt.n_a], fmt.n_a)[0]) + 1
    if theta > len(codebook):
        raise CodecError(f"theta={theta} is not in the codebook (1..{len(codebook)})")
    k = codebook.template(theta).k
    expected = fmt.payload_bytes(k)
    if len(data) != expected:
        what = "truncated" if len(data) < expected else "too long"
        raise CodecError(f"{what} payload: {len(data)} bytes, theta={theta} needs {expected}")
    n_body = fmt.body_bits(k)
    if bits[n_body:].any():
        raise CodecError("non-zero padding bits after the body")
    codes = _from_bits(bits[fmt.n_a : n_body], fmt.bits_per_value)
    if fmt.transmit_variance:
        codes = codes.reshape(k, 2)
        mean = fmt.mean_quantiser.decode(codes[:, 0])
        variance = fmt.var_quantiser.decode(codes[:, 1])
    else:
        mean, variance = fmt.mean_quantiser.decode(codes), None
    return SensorMessage(sensor_id, t, (row, col), theta, mean, variance)


def _check_position(position: Cell, codebook: Codebook, map_shape: tuple[int, int]) -> None:
    H, W = map_shape
    if not (position[0] < H and position[1] < W):
        raise CodecError(f"position {position} is off the {H}x{W} map")
    if not window_fits(position, codebook.window, map_shape):
        h, w = codebook.window
        raise CodecError(
            f"the {h}x{w} window centred on {position} does not fit on the {H}x{W} map"
        )


# -- to the decoder's constraint type ---------------------------------------------


def to_abstraction(
    msg: SensorMessage,
    codebook: Codebook,
    fmt: PayloadFormat,
    map_shape: tuple[int, int],
    *,
    quantised: bool = True,
) -> Abstraction:
    """Place ``msg``'s template at ``msg.position`` as a received :class:`Abstraction`.

    ``mean_tol`` / ``var_tol`` are the quantisers' half steps when ``quantised``
    (the message went through the codec), else 0 (the paper's exact model). The
    variance is dropped when ``fmt.transmit_variance`` is False.
    """
    try:
        template = codebook.template(msg.theta)
        cells, group = place(template, msg.position, map_shape)
    except (CodebookError, ValueError) as e:
        raise CodecError(f"message from sensor {msg.sensor_id} at t={msg.t}: {e}") from None
    variance = msg.variance if fmt.transmit_variance else None
    for name, values in (("mean", msg.mean), ("variance", variance)):
        if values is not None and np.shape(values) != (template.k,):
            raise CodecError(
                f"message from sensor {msg.sensor_id} at t={msg.t}: {name} has shape "
                f"{np.shape(values)}, template {template.name!r} needs ({template.k},)"
            )
    return Abstraction(
        theta=msg.theta,
        cells=cells,
        group=group,
        mean=msg.mean,
        variance=variance,
        mean_tol=fmt.mean_quantiser.tolerance if quantised else 0.0,
        var_tol=fmt.var_quantiser.tolerance if quantised and variance is not None else 0.0,
        sender=msg.sensor_id,
        t=msg.t,
    )


__all__ = [
    "FORMAT_VERSION",
    "HEADER_BYTES",
    "CodecError",
    "PayloadFormat",
    "SensorMessage",
    "check_codebook_fits",
    "decode_message",
    "encode_message",
    "to_abstraction",
]

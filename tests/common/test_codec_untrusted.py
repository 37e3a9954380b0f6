"""The codec (Eq. (bit_abstr)) on untrusted bytes: truncations, bad headers, padding, random and
mutated payloads only ever raise CodecError."""

from __future__ import annotations

import contextlib
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.codec import (
    FORMAT_VERSION,
    HEADER_BYTES,
    CodecError,
    PayloadFormat,
    decode_message,
    encode_message,
)
from tests.common.codec_helpers import CB, FMT, FORMATS, MAP, make_message, valid_payload

# -- decoding bad bytes ---------------------------------------------------------------


@pytest.mark.parametrize("theta", [1, 10])
def test_every_truncation_is_rejected(theta):
    data = valid_payload(theta)
    for n in range(len(data)):
        with pytest.raises(CodecError, match="truncated"):
            decode_message(data[:n], CB, FMT, MAP)


@pytest.mark.parametrize("extra", [b"\x00", b"\x01", b"\x00" * 20])
def test_extra_bytes_are_rejected(extra):
    with pytest.raises(CodecError, match="too long"):
        decode_message(valid_payload() + extra, CB, FMT, MAP)


def test_non_zero_padding_is_rejected():
    data = valid_payload(10)  # 28 body bits: the last 4 bits are padding
    for bit in range(4):
        bad = data[:-1] + bytes([data[-1] | (1 << bit)])
        with pytest.raises(CodecError, match="padding"):
            decode_message(bad, CB, FMT, MAP)


def test_unknown_version_is_rejected():
    data = valid_payload()
    for version in (0, 2, 255):
        with pytest.raises(CodecError, match="version"):
            decode_message(bytes([version]) + data[1:], CB, FMT, MAP)


def test_theta_not_in_codebook_is_rejected():
    data = bytearray(valid_payload(10))
    for code in range(10, 16):  # theta 11 .. 16
        data[HEADER_BYTES] = (code << 4) | (data[HEADER_BYTES] & 0x0F)
        with pytest.raises(CodecError, match=f"theta={code + 1} is not in the codebook"):
            decode_message(bytes(data), CB, FMT, MAP)


@pytest.mark.parametrize(
    ("position", "fault"),
    [
        ((64, 10), "off the"),
        ((10, 70), "off the"),
        ((2, 10), "does not fit"),
        ((10, 61), "does not fit"),
        ((0, 0), "does not fit"),
    ],
)
def test_bad_positions_are_rejected(position, fault):
    data = encode_message(make_message(10, [0.5], np.array([0.0]), position=position), CB, FMT)
    with pytest.raises(CodecError, match=fault):
        decode_message(data, CB, FMT, MAP)


@pytest.mark.parametrize("data", ["text", None, 12, [1, 2, 3]])
def test_non_bytes_are_rejected(data):
    with pytest.raises(CodecError, match="must be bytes"):
        decode_message(data, CB, FMT, MAP)


def test_bytearray_and_memoryview_accepted():
    data = valid_payload()
    for form in (bytearray(data), memoryview(data)):
        assert decode_message(form, CB, FMT, MAP).theta == 3


def _check_accepted(data: bytes, fmt: PayloadFormat) -> None:
    """A decoded payload is in range and canonical: re-encoding gives the same bytes."""
    msg = decode_message(data, CB, fmt, MAP)
    assert msg.theta in CB.thetas
    assert np.all((msg.mean >= 0) & (msg.mean <= 1))
    if msg.variance is not None:
        assert np.all((msg.variance >= 0) & (msg.variance <= 0.25))
    assert encode_message(msg, CB, fmt) == data


@settings(derandomize=True, deadline=None, max_examples=400)
@given(
    data=st.binary(max_size=200),
    prefix=st.sampled_from(["none", "version", "header"]),
    row=st.integers(3, MAP[0] - 4),
    fmt=st.sampled_from(FORMATS),
)
def test_random_bytes_only_raise_codec_error(data, prefix, row, fmt):
    """Random bytes, behind nothing, a valid version byte, or a whole valid header."""
    if prefix == "version":
        data = bytes([FORMAT_VERSION]) + data
    elif prefix == "header":
        data = struct.pack(">BBHHH", FORMAT_VERSION, 9, 99, row, MAP[1] - 4 - row % 5) + data
    with contextlib.suppress(CodecError):
        _check_accepted(data, fmt)


@settings(derandomize=True, deadline=None, max_examples=200)
@given(theta=st.integers(1, 10), fmt=st.sampled_from(FORMATS), seed=st.integers(0, 2**32 - 1))
def test_random_bodies_of_the_right_length(theta, fmt, seed):
    """Random body bits behind a valid header and theta: accepted iff the padding is zero."""
    k = CB.template(theta).k
    n_body = fmt.body_bits(k)
    rng = np.random.default_rng(seed)
    bits = rng.integers(0, 2, 8 * (fmt.payload_bytes(k) - HEADER_BYTES), dtype=np.uint8)
    bits[: fmt.n_a] = [int(b) for b in format(theta - 1, f"0{fmt.n_a}b")]
    header = struct.pack(">BBHHH", FORMAT_VERSION, 0, 0, 10, 10)
    data = header + np.packbits(bits).tobytes()
    if bits[n_body:].any():
        with pytest.raises(CodecError, match="padding"):
            decode_message(data, CB, fmt, MAP)
    else:
        _check_accepted(data, fmt)


@settings(derandomize=True, deadline=None, max_examples=300)
@given(
    theta=st.integers(1, 10),
    fmt=st.sampled_from(FORMATS),
    flips=st.lists(st.integers(0, 10_000), max_size=4),
    cut=st.integers(0, 400),
    tail=st.binary(max_size=3),
)
def test_mutated_payloads_only_raise_codec_error(theta, fmt, flips, cut, tail):
    data = bytearray(valid_payload(theta, fmt))
    for f in flips:
        bit = f % (8 * len(data))
        data[bit // 8] ^= 0x80 >> (bit % 8)
    mutated = bytes(data[: max(len(data) - cut, 0)] if cut < 200 else data) + tail
    with contextlib.suppress(CodecError):
        _check_accepted(mutated, fmt)


def test_single_bit_flips_in_the_body_decode_or_raise_codec_error():
    data = valid_payload(5)
    outcomes = {"ok": 0, "error": 0}
    for bit in range(8 * HEADER_BYTES, 8 * len(data)):
        bad = bytearray(data)
        bad[bit // 8] ^= 0x80 >> (bit % 8)
        try:
            _check_accepted(bytes(bad), FMT)
            outcomes["ok"] += 1
        except CodecError:
            outcomes["error"] += 1
    # flips of value bits decode to other values; flips of theta or padding bits are rejected
    assert outcomes["ok"] > 0 and outcomes["error"] > 0

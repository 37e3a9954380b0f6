"""The bit-exact codec (Eq. (bit_abstr)): bit counts, hand-built payloads, round trips, encoding
errors and placing a message on the map."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from common.codebook import Codebook, CodebookError, Template
from common.codec import (
    FORMAT_VERSION,
    HEADER_BYTES,
    CodecError,
    PayloadFormat,
    SensorMessage,
    decode_message,
    encode_message,
    to_abstraction,
)
from common.compression import compress, place
from common.constraints import Abstraction
from common.params import Params
from tests.common.codec_helpers import (
    CB,
    FMT,
    FMT_NO_VAR,
    FORMATS,
    MAP,
    make_message,
    valid_payload,
)


def _bits(data: bytes) -> str:
    return "".join(format(b, "08b") for b in data)


# -- bit counts ---------------------------------------------------------------------


def test_body_bits_hand_worked():
    assert FMT.body_bits(49) == 4 + 49 * 24 == 1180
    assert FMT_NO_VAR.body_bits(49) == 4 + 49 * 12 == 592
    assert FMT.body_bits(1) == 28
    assert FMT.payload_bytes(49) == HEADER_BYTES + 148
    assert FMT_NO_VAR.payload_bytes(49) == HEADER_BYTES + 74
    assert HEADER_BYTES == 8


@pytest.mark.parametrize("transmit_variance", [True, False])
def test_body_bits_follow_the_params(transmit_variance):
    # Eq. (bit_abstr) by hand: n^theta = n_a + k n_m, n_m halved without the variance
    params = Params(n_m=16, n_a=5, transmit_variance=transmit_variance)
    fmt = PayloadFormat.from_params(params)
    assert (fmt.n_m, fmt.n_a, fmt.transmit_variance) == (16, 5, transmit_variance)
    per_cell = 16 if transmit_variance else 8
    for k in (1, 7, 49):
        assert fmt.body_bits(k) == 5 + k * per_cell


@pytest.mark.parametrize("fmt", [FMT, FMT_NO_VAR, PayloadFormat(n_m=10, n_a=5)])
@pytest.mark.parametrize("theta", range(1, 11))
def test_payload_length_is_header_plus_body_bytes(fmt, theta):
    t = CB.template(theta)
    data = encode_message(make_message(theta, np.full(t.k, 0.3), np.full(t.k, 0.01)), CB, fmt)
    assert len(data) == HEADER_BYTES + math.ceil(fmt.body_bits(t.k) / 8) == fmt.payload_bytes(t.k)


def test_quantisers_of_the_format():
    assert FMT.mean_quantiser.bits == FMT.var_quantiser.bits == 12
    assert FMT.mean_quantiser.upper == 1.0 and FMT.var_quantiser.upper == 0.25
    assert FMT.mean_quantiser.step == 1 / 4095


@pytest.mark.parametrize(
    "kwargs",
    [
        {"n_m": 23},
        {"n_m": 0},
        {"n_m": 66},
        {"n_a": 0},
        {"n_a": 17},
        {"n_m": 24.0},
        {"transmit_variance": 1},
    ],
)
def test_bad_formats(kwargs):
    with pytest.raises(CodecError):
        PayloadFormat(**kwargs)


# -- hand-built payloads -----------------------------------------------------------------


def test_hand_built_payload_bit_by_bit():
    # theta = 10 (whole mean, k = 1), o = 1/3 -> code 1365 = 0x555, V = 1/4 -> code 4095 = 0xFFF
    msg = make_message(10, [1 / 3], np.array([0.25]), sensor_id=3, t=258, position=(5, 300))
    data = encode_message(msg, CB, FMT)
    header = bytes([FORMAT_VERSION, 3, 0x01, 0x02, 0x00, 0x05, 0x01, 0x2C])
    # body bits: 1001 (theta-1 = 9) | 0101 0101 0101 | 1111 1111 1111 | 0000 padding
    assert data == header + bytes([0b1001_0101, 0b0101_0101, 0b1111_1111, 0b1111_0000])
    back = decode_message(data, CB, FMT, (20, 400))
    assert (back.sensor_id, back.t, back.position, back.theta) == (3, 258, (5, 300), 10)
    np.testing.assert_allclose(back.mean, [1365 / 4095])
    np.testing.assert_array_equal(back.variance, [0.25])


def test_hand_built_rows_without_variance_has_no_padding():
    means = np.array([0, 1, 0.5, 0.25, 1 / 4095, 4094 / 4095, 0.1])
    data = encode_message(make_message(8, means, None), CB, FMT_NO_VAR)
    assert len(data) == HEADER_BYTES + 11  # 4 + 7 * 12 = 88 bits, a whole number of bytes
    # 0.5 * 4095 = 2047.5 -> 2048 (ties to even); 0.1 * 4095 = 409.5 -> 410
    codes = [0, 4095, 2048, 1024, 1, 4094, 410]
    assert _bits(data[HEADER_BYTES:]) == "0111" + "".join(format(c, "012b") for c in codes)


def test_hand_built_odd_widths_custom_format():
    # 3 templates on a 3x3 window, n_a = 2, n_m = 6 (3 bits per value, step 1/7 and 1/28)
    cb = Codebook(
        tuple(
            Template(n, 3, 3, g)
            for n, g in (("one", ((4,),)), ("two", ((0, 1), (8,))), ("all", (tuple(range(9)),)))
        )
    )
    fmt = PayloadFormat(n_m=6, n_a=2)
    msg = make_message(2, [3 / 7, 1.0], np.array([0.25, 0.0]), position=(1, 1))
    data = encode_message(msg, cb, fmt)
    # 01 | 011 111 | 111 000 | 00 padding
    assert data[HEADER_BYTES:] == bytes([0b0101_1111, 0b1110_0000])
    back = decode_message(data, cb, fmt, (3, 3))
    np.testing.assert_allclose(back.mean, [3 / 7, 1.0])
    np.testing.assert_allclose(back.variance, [0.25, 0.0])


# -- round trips ---------------------------------------------------------------------------


@settings(derandomize=True, deadline=None, max_examples=150)
@given(
    fmt=st.sampled_from(FORMATS),
    theta=st.integers(1, 10),
    sensor_id=st.integers(0, 255),
    t=st.integers(0, 65535),
    row=st.integers(3, MAP[0] - 4),
    col=st.integers(3, MAP[1] - 4),
    mean=hnp.arrays(np.float64, 49, elements=st.floats(0.0, 1.0)),
    var=hnp.arrays(np.float64, 49, elements=st.floats(0.0, 0.25)),
)
def test_round_trip_within_half_step_and_exact_codes(fmt, theta, sensor_id, t, row, col, mean, var):
    k = CB.template(theta).k
    msg = SensorMessage(sensor_id, t, (row, col), theta, mean[:k], var[:k])
    data = encode_message(msg, CB, fmt)
    back = decode_message(data, CB, fmt, MAP)
    assert (back.sensor_id, back.t, back.position, back.theta) == (sensor_id, t, (row, col), theta)
    assert np.all(np.abs(back.mean - mean[:k]) <= fmt.mean_quantiser.tolerance)
    if fmt.transmit_variance:
        assert np.all(np.abs(back.variance - var[:k]) <= fmt.var_quantiser.tolerance)
    else:
        assert back.variance is None
    assert encode_message(back, CB, fmt) == data  # dequantised values re-encode to the same codes


def test_round_trip_of_a_compressed_map_window():
    rng = np.random.default_rng(5)
    world = rng.random(MAP)
    center = (30, 12)
    for theta in CB.thetas:
        t = CB.template(theta)
        o, V = compress(world[27:34, 9:16], t)
        back = decode_message(
            encode_message(make_message(theta, o, V, position=center), CB, FMT), CB, FMT, MAP
        )
        assert np.max(np.abs(back.mean - o)) <= FMT.mean_quantiser.tolerance
        assert np.max(np.abs(back.variance - V)) <= FMT.var_quantiser.tolerance


def test_out_of_range_values_are_clamped():
    data = encode_message(make_message(10, [1.5], np.array([-0.1])), CB, FMT)
    back = decode_message(data, CB, FMT, MAP)
    assert back.mean[0] == 1.0 and back.variance[0] == 0.0


# -- encoding errors ----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("msg", "fault"),
    [
        (make_message(11, [0.5], np.array([0.0])), "theta=11"),
        (make_message(0, [0.5], np.array([0.0])), "theta=0"),
        (make_message(10, [0.5, 0.5], np.array([0.0])), r"mean must have shape \(1,\)"),
        (make_message(10, [0.5], None), "variance is None"),
        (make_message(10, [0.5], np.array([0.0, 0.1])), "variance must have shape"),
        (make_message(10, [np.nan], np.array([0.0])), "NaN"),
        (make_message(10, [0.5], np.array([0.0]), sensor_id=256), "sensor_id"),
        (make_message(10, [0.5], np.array([0.0]), t=65536), "t must be"),
        (make_message(10, [0.5], np.array([0.0]), t=-1), "t must be"),
        (make_message(10, [0.5], np.array([0.0]), position=(-1, 3)), "position row"),
        (make_message(10, [0.5], np.array([0.0]), position=(3, 1.5)), "position col"),
        (make_message(10, [0.5], np.array([0.0]), position=(3,)), "position must be"),
    ],
)
def test_encode_errors_name_the_field(msg, fault):
    with pytest.raises(CodecError, match=fault):
        encode_message(msg, CB, FMT)


def test_variance_ignored_when_not_transmitted():
    a = encode_message(make_message(10, [0.5], np.array([0.1])), CB, FMT_NO_VAR)
    b = encode_message(make_message(10, [0.5], None), CB, FMT_NO_VAR)
    assert a == b and len(a) == HEADER_BYTES + 2  # 4 + 12 bits


def test_codebook_too_big_for_n_a():
    fmt = PayloadFormat(n_a=3)  # 8 addresses, the default codebook has 10 templates
    with pytest.raises(CodebookError, match="n_a = 3 bits address only 8"):
        fmt.check_codebook(CB)
    with pytest.raises(CodebookError):
        encode_message(make_message(1, np.zeros(49), np.zeros(49)), CB, fmt)
    with pytest.raises(CodebookError):
        decode_message(valid_payload(), CB, fmt, MAP)
    PayloadFormat(n_a=4).check_codebook(CB)  # 16 addresses: fine


# -- to_abstraction --------------------------------------------------------------------------


@pytest.mark.parametrize("theta", [1, 3, 8])
def test_to_abstraction_places_the_template(theta):
    back = decode_message(valid_payload(theta), CB, FMT, MAP)
    ab = to_abstraction(back, CB, FMT, MAP)
    assert isinstance(ab, Abstraction)
    cells, group = place(CB.template(theta), back.position, MAP)
    np.testing.assert_array_equal(ab.cells, cells)
    np.testing.assert_array_equal(ab.group, group)
    np.testing.assert_array_equal(ab.mean, back.mean)
    np.testing.assert_array_equal(ab.variance, back.variance)
    np.testing.assert_array_equal(ab.sizes, CB.template(theta).sizes)
    assert (ab.theta, ab.sender, ab.t, ab.k) == (theta, 1, 7, CB.template(theta).k)
    assert ab.mean_tol == FMT.mean_quantiser.tolerance and ab.mean_tol > 0.5 / 4095
    assert ab.var_tol == FMT.var_quantiser.tolerance and ab.var_tol > 0.125 / 4095


def test_to_abstraction_exact_and_without_variance():
    msg = make_message(8, np.full(7, 0.5), np.full(7, 0.01))
    exact = to_abstraction(msg, CB, FMT, MAP, quantised=False)
    assert exact.mean_tol == 0.0 and exact.var_tol == 0.0
    no_var = to_abstraction(msg, CB, FMT_NO_VAR, MAP)
    assert no_var.variance is None and no_var.var_tol == 0.0
    assert no_var.mean_tol == FMT_NO_VAR.mean_quantiser.tolerance


@pytest.mark.parametrize(
    ("msg", "fault"),
    [
        (make_message(12, [0.5], np.array([0.0])), "not in the codebook"),
        (make_message(10, [0.5], np.array([0.0]), position=(1, 1)), "does not fit"),
        (make_message(10, [0.5, 0.5], np.array([0.0])), "mean has shape"),
        (make_message(10, [0.5], np.array([0.0, 0.0])), "variance has shape"),
    ],
)
def test_to_abstraction_errors(msg, fault):
    with pytest.raises(CodecError, match=fault):
        to_abstraction(msg, CB, FMT, MAP)

"""compress (o = A^theta x, Eq. (variance)), place, and the uniform Quantiser."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from common.codebook import Template, default_codebook
from common.compression import CompressionError, Quantiser, compress, compress_all, place
from common.grid import window_indices

CB = default_codebook()

# A 7x7 window worked by hand, one row per line, with its row means and variances.
WINDOW = np.array(
    [
        [0, 0, 0, 0, 0, 0, 0],  # mean 0, V 0
        [1, 1, 1, 1, 1, 1, 1],  # mean 1, V 0
        [0, 1, 0, 1, 0, 1, 0],  # mean 3/7, V = (3/7)(4/7) = 12/49
        [0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5],  # mean 0.5, V 0
        [0, 0, 0, 0, 0, 0, 0.7],  # mean 0.1, V = (6 * 0.01 + 0.36) / 7 = 0.06
        [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7],  # mean 0.4, V = 0.28 / 7 = 0.04
        [1, 1, 1, 0, 0, 0, 0],  # mean 3/7, V = 12/49
    ]
)
ROW_MEANS = [0.0, 1.0, 3 / 7, 0.5, 0.1, 0.4, 3 / 7]
ROW_VARS = [0.0, 0.0, 12 / 49, 0.0, 0.06, 0.04, 12 / 49]


def test_rows_hand_worked():
    o, V = compress(WINDOW.ravel(), CB.template(8))
    np.testing.assert_allclose(o, ROW_MEANS, atol=1e-15)
    np.testing.assert_allclose(V, ROW_VARS, atol=1e-15)


def test_columns_hand_worked_on_the_transpose():
    o, V = compress(WINDOW.T.ravel(), CB.template(9))
    np.testing.assert_allclose(o, ROW_MEANS, atol=1e-15)
    np.testing.assert_allclose(V, ROW_VARS, atol=1e-15)


def test_full_resolution_has_zero_variance_and_whole_mean_is_population_variance():
    x = WINDOW.ravel()
    o, V = compress(x, CB.template(1))
    np.testing.assert_array_equal(o, x)
    np.testing.assert_array_equal(V, 0.0)
    o, V = compress(x, CB.template(10))
    # hand: sum of the row means / 7 and the law of total variance over the equal-sized rows
    mean = sum(ROW_MEANS) / 7
    total = sum(ROW_VARS) / 7 + sum((m - mean) ** 2 for m in ROW_MEANS) / 7
    np.testing.assert_allclose(o, [mean], atol=1e-15)
    np.testing.assert_allclose(V, [total], atol=1e-15)


def test_left_out_cells_do_not_matter():
    t = CB.template(2)  # centre 5x5, border grey
    x = WINDOW.copy()
    o1, V1 = compress(x.ravel(), t)
    x[0, :] = x[:, 0] = x[6, :] = x[:, 6] = 0.123
    o2, V2 = compress(x.ravel(), t)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(V1, V2)
    np.testing.assert_array_equal(o1, WINDOW[1:6, 1:6].ravel())


def test_two_d_window_accepted():
    for theta in CB.thetas:
        a = compress(WINDOW, CB.template(theta))
        b = compress(WINDOW.ravel(), CB.template(theta))
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])


def _slow_compress(x: np.ndarray, t: Template) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (variance) from the dense A^theta, term by term."""
    A = t.matrix().toarray()
    o = A @ x
    V = np.array([sum(A[i, j] * (x[j] - o[i]) ** 2 for j in range(x.size)) for i in range(t.k)])
    return o, V


@settings(derandomize=True, deadline=None, max_examples=60)
@given(
    x=hnp.arrays(np.float64, 49, elements=st.floats(0.0, 1.0)),
    theta=st.integers(1, 10),
)
def test_compress_matches_slow_formulation_and_bounds(x, theta):
    t = CB.template(theta)
    o, V = compress(x, t)
    o_ref, V_ref = _slow_compress(x, t)
    assert o.shape == V.shape == (t.k,)
    np.testing.assert_allclose(o, o_ref, atol=1e-12)
    np.testing.assert_allclose(V, V_ref, atol=1e-12)
    assert np.all(o >= 0.0) and np.all(o <= 1.0)
    assert np.all(V >= 0.0) and np.all(V <= 0.25 + 1e-15)


def test_variance_reaches_one_quarter():
    x = np.zeros(49)
    x[:24] = 1.0  # whole mean 24/49, V = (24/49)(25/49), just under 1/4
    _, V = compress(x, CB.template(10))
    np.testing.assert_allclose(V, [24 * 25 / 49**2])
    t = Template("pair", 1, 3, ((0, 2),))
    _, V = compress(np.array([0.0, 0.3, 1.0]), t)
    np.testing.assert_allclose(V, [0.25])


def test_compress_all_is_per_theta():
    out = compress_all(WINDOW, CB)
    assert len(out) == 10
    np.testing.assert_allclose(out[7][0], ROW_MEANS, atol=1e-15)


@pytest.mark.parametrize(
    ("values", "fault"),
    [
        (np.zeros(48), "shape"),
        (np.zeros((7, 6)), "shape"),
        (np.full(49, 1.5), r"\[0, 1\]"),
        (np.full(49, -0.1), r"\[0, 1\]"),
        (np.full(49, np.nan), r"\[0, 1\]"),
    ],
)
def test_compress_rejects_bad_windows(values, fault):
    with pytest.raises(CompressionError, match=fault):
        compress(values, CB.template(1))
    assert issubclass(CompressionError, ValueError)


# -- place -------------------------------------------------------------------------


def test_place_hand_worked():
    cells, group = place(CB.template(8), (5, 10), (20, 30))
    # window rows 2..8, cols 7..13; window row 0 is map row 2: flat 2*30 + 7 .. 2*30 + 13
    np.testing.assert_array_equal(cells[:7], np.arange(67, 74))
    np.testing.assert_array_equal(group, np.repeat(np.arange(7), 7))
    np.testing.assert_array_equal(cells[-7:], np.arange(8 * 30 + 7, 8 * 30 + 14))
    cells, group = place(CB.template(2), (3, 3), (7, 7))
    np.testing.assert_array_equal(cells, [r * 7 + c for r in range(1, 6) for c in range(1, 6)])
    np.testing.assert_array_equal(group, np.arange(25))


@pytest.mark.parametrize("theta", range(1, 11))
def test_place_then_map_means_equal_compress(theta):
    rng = np.random.default_rng(theta)
    shape = (15, 12)
    world = rng.random(shape)
    center = (8, 4)
    t = CB.template(theta)
    cells, group = place(t, center, shape)
    window = world.ravel()[window_indices(center, t.window, shape)]
    o, V = compress(window, t)
    flat = world.ravel()
    for i in range(t.k):
        members = flat[cells[group == i]]
        assert members.size == t.sizes[i]
        np.testing.assert_allclose([members.mean(), members.var()], [o[i], V[i]], atol=1e-14)


@pytest.mark.parametrize("center", [(2, 5), (5, 2), (17, 5), (5, 27), (-1, 5), (30, 30)])
def test_place_rejects_windows_off_the_map(center):
    with pytest.raises(ValueError, match="does not fit"):
        place(CB.template(1), center, (20, 30))


def test_place_returns_fresh_arrays():
    t = CB.template(8)
    _, group = place(t, (3, 3), (7, 7))
    group[:] = 0
    assert t.member_group[-1] == 6


# -- Quantiser ---------------------------------------------------------------------


def test_quantiser_hand_worked():
    q = Quantiser(2, 1.0)  # levels 0, 1/3, 2/3, 1
    assert q.levels == 4
    assert q.step == pytest.approx(1 / 3)
    assert q.tolerance == pytest.approx(1 / 6) and q.tolerance > 1 / 6
    codes = q.encode([0.0, 0.16, 0.17, 0.6, 0.9, 1.2, -1.0])
    np.testing.assert_array_equal(codes, [0, 0, 1, 2, 3, 3, 0])
    np.testing.assert_allclose(q.decode(codes), [0, 0, 1 / 3, 2 / 3, 1, 1, 0])
    v = Quantiser(12, 0.25)
    assert v.step == 0.25 / 4095
    assert v.encode([0.25])[0] == 4095 and v.decode([4095])[0] == 0.25


@pytest.mark.parametrize(("bits", "upper"), [(1, 1.0), (5, 0.25), (12, 1.0), (12, 0.25)])
def test_quantiser_codes_round_trip_exactly(bits, upper):
    q = Quantiser(bits, upper)
    codes = np.arange(q.levels, dtype=np.uint64)
    values = q.decode(codes)
    assert values.max() <= upper and values.min() == 0.0
    np.testing.assert_array_equal(q.encode(values), codes)


@settings(derandomize=True, deadline=None, max_examples=100)
@given(
    bits=st.integers(1, 32),
    upper=st.sampled_from([1.0, 0.25]),
    frac=hnp.arrays(np.float64, 8, elements=st.floats(0.0, 1.0)),
)
def test_quantiser_error_within_tolerance(bits, upper, frac):
    q = Quantiser(bits, upper)
    v = frac * upper
    err = np.abs(q.decode(q.encode(v)) - v)
    assert np.all(err <= q.tolerance)


@pytest.mark.parametrize(
    ("bits", "upper"), [(0, 1.0), (33, 1.0), (True, 1.0), (4, 0.0), (4, float("inf")), (4, -1.0)]
)
def test_quantiser_rejects_bad_config(bits, upper):
    with pytest.raises(CompressionError):
        Quantiser(bits, upper)


def test_quantiser_rejects_nan_and_bad_codes():
    q = Quantiser(4, 1.0)
    with pytest.raises(CompressionError, match="finite"):
        q.encode([np.nan])
    with pytest.raises(CompressionError, match=r"0\.\.15"):
        q.decode([16])
    with pytest.raises(CompressionError, match=r"0\.\.15"):
        q.decode([-1])


@pytest.mark.parametrize("bits", [12, 24, 28, 32])
@pytest.mark.parametrize("upper", [1.0, 0.25])
def test_quantiser_tolerance_holds_at_half_steps_of_wide_codes(bits, upper):
    """Values on and next to the midpoints between levels, where rounding is most fragile."""
    q = Quantiser(bits, upper)
    codes = np.random.default_rng(bits).integers(0, q.levels - 1, 20_000)
    mid = (codes + 0.5) * q.step
    v = np.concatenate([mid, np.nextafter(mid, 0.0), np.nextafter(mid, 2.0)])
    v = v[v <= upper]
    assert np.all(np.abs(q.decode(q.encode(v)) - v) <= q.tolerance)

"""Eq. (bounds): the uncertainty bound h, hand-worked, against a loop, as a true bound."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.constraints import Abstraction, ConstraintSet
from common.decoding import IncrementalDecoder, decode
from common.uncertainty import uncertainty_bound, uncertainty_interval
from tests.reference_decoder import (
    make_case,
    random_partition,
    reference_ranges,
    smooth_map,
    window_abstraction,
)

SQUARE = np.array([0, 1, 4, 5])  # a 2 x 2 group on a 4 x 4 map (flat indices)


def one_group(cells, mean, var, *, mean_tol=0.0, var_tol=0.0) -> Abstraction:
    cells = np.asarray(cells)
    return Abstraction(theta=0, cells=cells, group=np.zeros(cells.size, dtype=int), mean=[mean],
                       variance=None if var is None else [var], mean_tol=mean_tol,
                       var_tol=var_tol)


def bound(n: int, *abstractions: Abstraction) -> np.ndarray:
    cs = ConstraintSet(n)
    for ab in abstractions:
        cs.add(ab)
    return uncertainty_bound(cs)


def test_paper_formula_on_a_2x2_group() -> None:
    # o = 0.4, V = 0.01, N = 4: nu = sqrt(4 * 0.01) = 0.2, h = (0.2 + 0.4) + (0.2 - 0.4) = 0.4
    h = bound(16, one_group(SQUARE, 0.4, 0.01))
    np.testing.assert_allclose(h[SQUARE], 0.4)
    np.testing.assert_array_equal(np.delete(h, SQUARE), 1.0)  # no information


def test_overlapping_groups_take_both_minima() -> None:
    # cell 5 in the 2 x 2 group (o=.4, nu=.2) and in {5, 6} (o=.5, V=.0025, nu=sqrt(.005)):
    # h_5 = min(.6, .5 + nu) + min(.2 - .4, nu - .5) = 2 nu
    nu = np.sqrt(2 * 0.0025)
    h = bound(16, one_group(SQUARE, 0.4, 0.01), one_group([5, 6], 0.5, 0.0025))
    np.testing.assert_allclose(h[[0, 1, 4]], 0.4)
    np.testing.assert_allclose(h[[5, 6]], 2 * nu)


def test_interval_is_cut_by_the_box_and_the_mean() -> None:
    # o = 0.1, V = 0.04: the paper's interval [-0.3, 0.5] is cut to [0, 0.5] by the box and
    # to [0, 0.4] by x_j <= N o (the other cells are >= 0)
    cs = ConstraintSet(16)
    cs.add(one_group(SQUARE, 0.1, 0.04))
    lower, upper = uncertainty_interval(cs)
    np.testing.assert_allclose(lower[SQUARE], 0.0)
    np.testing.assert_allclose(upper[SQUARE], 0.4)
    np.testing.assert_allclose(uncertainty_bound(cs)[SQUARE], 0.4)


@pytest.mark.parametrize(("mean", "lo", "hi"), [(0.1, 0.0, 0.4), (0.9, 0.6, 1.0), (0.5, 0.0, 1.0)])
def test_without_variance_the_mean_and_box_bound_it(mean: float, lo: float, hi: float) -> None:
    cs = ConstraintSet(16)
    cs.add(one_group(SQUARE, mean, None))
    lower, upper = uncertainty_interval(cs)
    np.testing.assert_allclose([lower[0], upper[0]], [lo, hi], atol=1e-12)


def test_observed_cells_have_zero_uncertainty() -> None:
    cs = ConstraintSet(16)
    cs.add(one_group(SQUARE, 0.4, 0.01))
    cs.observe_exact(np.array([1, 9]), np.array([0.3, 0.7]))
    h = uncertainty_bound(cs)
    assert h[1] == 0.0 and h[9] == 0.0 and h[0] == pytest.approx(0.4)


def test_quantisation_widens_the_interval() -> None:
    # o = 0.4 +- 0.01, V <= 0.01 + 0.0025: [0.4 - 0.01 - nu, 0.4 + 0.01 + nu], nu = sqrt(4 * .0125)
    nu = np.sqrt(4 * 0.0125)
    h = bound(16, one_group(SQUARE, 0.4, 0.01, mean_tol=0.01, var_tol=0.0025))
    np.testing.assert_allclose(h[SQUARE], 2 * (0.01 + nu))


def slow_bound(cs: ConstraintSet) -> np.ndarray:
    """Cell by cell, compressed cell by compressed cell, with the documented conventions."""
    h = np.ones(cs.n_cells)
    for j in range(cs.n_cells):
        if not np.isnan(cs.exact[j]):
            h[j] = 0.0
            continue
        lo, hi = 0.0, 1.0
        for ab in cs.abstractions:
            for i in range(ab.k):
                members = ab.members(i)
                if j not in members:
                    continue
                n, o = members.size, ab.mean[i]
                hi = min(hi, n * (o + ab.mean_tol))
                lo = max(lo, 1 - n * (1 - o + ab.mean_tol))
                if ab.variance is not None:
                    nu = np.sqrt(n * (ab.variance[i] + ab.var_tol))
                    hi = min(hi, o + ab.mean_tol + nu)
                    lo = max(lo, o - ab.mean_tol - nu)
        h[j] = min(max(hi - lo, 0.0), 1.0)
    return h


@pytest.mark.parametrize(("quantum", "variance"), [(0.0, True), (1 / 4095, True), (0.0, False)])
def test_vectorised_equals_the_loop(quantum: float, variance: bool) -> None:
    case = make_case(11, shape=(14, 14), sensors=2, steps=4, quantum=quantum,
                     var_quantum=quantum / 4, variance=variance, observe=1)
    np.testing.assert_allclose(uncertainty_bound(case.cs), slow_bound(case.cs), atol=1e-12)


@settings(derandomize=True, deadline=None, max_examples=40)
@given(seed=st.integers(0, 2**31 - 1), bits=st.sampled_from([0, 4, 8, 12]),
       variance=st.booleans())
def test_the_true_map_lies_in_the_interval(seed: int, bits: int, variance: bool) -> None:
    rng = np.random.default_rng(seed)
    shape = (12, 12)
    truth = smooth_map(rng, shape, sigma=float(rng.uniform(0.5, 3))).ravel()
    quantum = 1 / (2**bits - 1) if bits else 0.0
    cs = ConstraintSet(truth.size)
    for _ in range(4):
        centre = (int(rng.integers(3, 9)), int(rng.integers(3, 9)))
        cs.add(window_abstraction(truth, shape, centre, random_partition(rng), variance=variance,
                                  quantum=quantum, var_quantum=quantum / 4))
    lower, upper = uncertainty_interval(cs)
    assert np.all(lower <= truth + 1e-12) and np.all(truth <= upper + 1e-12)


@pytest.mark.parametrize("quantum", [0.0, 1 / 4095])
def test_h_bounds_the_decoder_error(quantum: float) -> None:
    for seed in (1, 2):
        case = make_case(seed, sensors=3, steps=6, quantum=quantum, var_quantum=quantum / 4,
                         observe=1)
        xhat = decode(case.cs).xhat
        lower, upper = uncertainty_interval(case.cs)
        assert np.all(lower - 1e-9 <= xhat) and np.all(xhat <= upper + 1e-9)
        assert np.all(uncertainty_bound(case.cs) >= np.abs(case.truth - xhat) - 1e-9)


def test_incremental_bound_equals_the_batch_bound() -> None:
    case = make_case(4, sensors=2, steps=5, observe=1)
    *history, last = case.cs.abstractions
    dec = IncrementalDecoder(case.cs.n_cells)
    for ab in history:
        dec.add(ab)
    dec.observe_exact(np.flatnonzero(~np.isnan(case.cs.exact)),
                      case.cs.exact[~np.isnan(case.cs.exact)])
    np.testing.assert_array_equal(dec.uncertainty_bound_with(last), uncertainty_bound(case.cs))
    dec.add(last)
    np.testing.assert_array_equal(dec.uncertainty_bound(), uncertainty_bound(case.cs))


@pytest.mark.parametrize(("seed", "quantum"), [(5, 0.0), (6, 1 / 255)])
def test_proposition_1_h_bounds_the_range_of_every_cell_over_the_set(seed, quantum) -> None:
    """Proposition 1 as stated: h_j >= H_j = max x_j - min x_j over C_t (slow cvxpy ranges),
    on every cell with information that the Actor has not observed."""
    case = make_case(seed, shape=(10, 10), sensors=2, steps=2, quantum=quantum,
                     var_quantum=quantum / 4, observe=1)
    h = uncertainty_bound(case.cs)
    cells = np.flatnonzero((h < 1.0) & np.isnan(case.cs.exact))
    assert cells.size >= 20  # enough cells carry information for the check to mean something
    gaps = h[cells] - reference_ranges(case.cs, cells)
    assert gaps.min() >= -1e-6, (cells[gaps.argmin()], gaps.min())

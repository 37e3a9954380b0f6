"""common.uncertainty.free_share_bound: Cantelli's bound on a compressed cell's share of
traversable cells (plan_on = "majority"), hand-worked, tight, and a true bound."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.constraints import Abstraction
from common.uncertainty import free_share_bound
from tests.reference_decoder import random_partition, smooth_map, window_abstraction

EPS = 0.501


def group_of(values, *, variance: bool = True, mean_tol: float = 0.0,
             var_tol: float = 0.0) -> Abstraction:
    """One compressed cell over cells 0..n-1 with the exact mean and variance of ``values``."""
    v = np.asarray(values, dtype=float)
    return Abstraction(theta=0, cells=np.arange(v.size), group=np.zeros(v.size, dtype=int),
                       mean=[v.mean()], variance=[v.var()] if variance else None,
                       mean_tol=mean_tol, var_tol=var_tol)


def q_of(ab: Abstraction) -> float:
    cells, q = free_share_bound(ab, EPS)
    assert np.array_equal(cells, ab.cells) and np.all(q == q[0])  # one group: one bound
    return float(q[0])


def test_hand_worked_window_of_three_walls_and_one_free_cell():
    # [1, 1, 1, 0]: m = 0.75, V = 0.1875, k = m - eps = 0.249: q = V / (V + k^2)
    assert q_of(group_of([1, 1, 1, 0])) == pytest.approx(0.1875 / (0.1875 + 0.249 ** 2))
    # the true free share (1/4) is below it: the bound is no proof the window is a wall
    assert q_of(group_of([1, 1, 1, 0])) == pytest.approx(0.7515, abs=1e-4)


def test_a_uniform_wall_is_all_blocked_and_a_mean_at_or_below_eps_bounds_nothing():
    assert q_of(group_of([0.9] * 4)) == 0.0  # V = 0: every cell is 0.9 > eps
    assert q_of(group_of([0.501] * 4)) == 1.0  # k = 0: nothing
    assert q_of(group_of([0.3, 0.6, 0.9, 0.0])) == 1.0  # m = 0.45 <= eps


def test_the_bound_is_attained_by_two_values():
    # one cell at eps (free) and three at 1: m - eps = (3/4)(1 - eps), V = (3/16)(1 - eps)^2
    # and q = V / (V + k^2) = (3/16) / (3/16 + 9/16) = 1/4, the true free share
    assert q_of(group_of([EPS, 1.0, 1.0, 1.0])) == pytest.approx(0.25, abs=1e-12)


def test_without_the_variance_the_box_bounds_the_spread():
    # m = 0.9: values in [0, 1] have V <= m (1 - m) = 0.09; k = 0.399
    q = q_of(group_of([0.9] * 4, variance=False))
    assert q == pytest.approx(0.09 / (0.09 + 0.399 ** 2))
    # a transmitted variance above the box's is cut to the box's
    big = Abstraction(theta=0, cells=np.arange(4), group=np.zeros(4, dtype=int), mean=[0.9],
                      variance=[0.5])
    assert q_of(big) == pytest.approx(q)


def test_quantisation_takes_the_least_mean_and_the_largest_variance():
    exact = q_of(group_of([1, 1, 1, 0]))
    wide = q_of(group_of([1, 1, 1, 0], mean_tol=0.01, var_tol=0.004))
    assert wide == pytest.approx((0.1875 + 0.004) / (0.1875 + 0.004 + 0.239 ** 2))
    assert wide > exact


def test_every_member_gets_its_own_groups_bound():
    # two groups of a window: a wall [0.9, 0.9] and a mixed pair [1, 0] (m = 0.5 <= eps)
    ab = Abstraction(theta=0, cells=np.array([4, 5, 6, 7]), group=np.array([0, 0, 1, 1]),
                     mean=[0.9, 0.5], variance=[0.0, 0.25])
    cells, q = free_share_bound(ab, EPS)
    assert cells.tolist() == [4, 5, 6, 7] and q.tolist() == [0.0, 0.0, 1.0, 1.0]


@settings(derandomize=True, deadline=None, max_examples=60)
@given(seed=st.integers(0, 2**31 - 1), bits=st.sampled_from([0, 4, 8, 12]),
       variance=st.booleans())
def test_no_group_has_more_free_cells_than_its_bound(seed: int, bits: int, variance: bool):
    rng = np.random.default_rng(seed)
    shape = (12, 12)
    truth = smooth_map(rng, shape, sigma=float(rng.uniform(0.5, 3))).ravel()
    quantum = 1 / (2**bits - 1) if bits else 0.0
    centre = (int(rng.integers(3, 9)), int(rng.integers(3, 9)))
    ab = window_abstraction(truth, shape, centre, random_partition(rng), variance=variance,
                            quantum=quantum, var_quantum=quantum / 4)
    _cells, q = free_share_bound(ab, EPS)
    for g in np.unique(ab.group):  # the slow form: count each group's free cells
        members = ab.cells[ab.group == g]
        share = float(np.mean(truth[members] <= EPS))
        assert share <= q[ab.group == g][0] + 1e-12


def test_a_single_cell_without_the_variance_is_its_mean():
    # N_i = 1: no spread, so a mean above eps is a wall (0) and one at or below it is free
    ab = Abstraction(theta=1, cells=np.array([0, 1]), group=np.array([0, 1]), mean=[0.7, 0.4],
                     variance=None)
    assert free_share_bound(ab, EPS)[1].tolist() == [0.0, 1.0]

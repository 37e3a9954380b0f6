"""actor.plan_values: what the planner prices in each plan_on mode, worked by hand."""

from __future__ import annotations

import numpy as np
import pytest

from actor.plan_values import PLAN_ON, calibrated_mean, plan_values
from common.params import ConfigError, Params

EPS = 0.501

# four cells: seen free (0.1, exact), a whole-window mean of 0.3 over a mixed window
# (interval [0, 1]: undecided), a window proved free (upper 0.04), proved wall (lower 0.9)
XHAT = np.array([[0.1, 0.3, 0.02, 0.95]])
LOWER = np.array([[0.1, 0.0, 0.0, 0.9]])
UPPER = np.array([[0.1, 1.0, 0.04, 1.0]])
INFORMED = np.array([[True, True, True, True]])


def test_decode_is_the_paper():
    assert plan_values("decode", XHAT, LOWER, UPPER, eps=EPS) is XHAT


def test_interval_prices_undecided_cells_at_the_prior():
    y = plan_values("interval", XHAT, LOWER, UPPER, eps=EPS)
    assert y.tolist() == [[0.1, 0.5, 0.02, 0.95]]


def test_interval_clip_never_makes_an_undecided_wall():
    x = XHAT.copy()
    x[0, 1] = 0.7  # undecided, decoded above eps: not a wall unless proved
    y = plan_values("interval-clip", x, LOWER, UPPER, eps=EPS)
    assert y.tolist() == [[0.1, EPS, 0.02, 0.95]]


def test_lower_is_the_optimistic_bound():
    y = plan_values("lower", XHAT, LOWER, UPPER, eps=EPS)
    assert y.tolist() == [[0.1, 0.0, 0.0, 0.9]]


def test_calibrated_prices_unknown_cells_at_the_sensed_mean():
    # cell 0 seen by the Actor (0.0), cells 1-2 covered by Sensor data (0.2, 0.4: mean
    # 0.3), cells 3-4 unknown. The seen cell does not enter the mean (it is biased: the
    # Actor stands on free ground).
    x = np.array([[0.0, 0.2, 0.4, 0.5, 0.5]])
    seen = np.array([[True, False, False, False, False]])
    sensed = np.array([[False, True, True, False, False]])
    lower = np.array([[0.0, 0.1, 0.3, 0.0, 0.0]])
    upper = np.array([[0.0, 0.3, 0.6, 1.0, 1.0]])  # cell 2 undecided
    y = plan_values("calibrated", x, lower, upper, eps=EPS, sensed=sensed, seen=seen)
    assert y == pytest.approx(np.array([[0.0, 0.2, 0.4, 0.3, 0.3]]))
    y2 = plan_values("interval-calibrated", x, lower, upper, eps=EPS, sensed=sensed, seen=seen)
    assert y2 == pytest.approx(np.array([[0.0, 0.2, 0.3, 0.3, 0.3]]))
    x3 = x.copy()
    x3[0, 2] = 0.7  # undecided and above eps: clipped, not a wall
    y3 = plan_values("clip-calibrated", x3, lower, upper, eps=EPS, sensed=sensed, seen=seen)
    # the calibrated mean is of xhat itself: (0.2 + 0.7) / 2
    assert y3 == pytest.approx(np.array([[0.0, 0.2, EPS, 0.45, 0.45]]))
    # no Sensor data: the prior, as the paper prices it
    x4 = np.array([[0.0, 0.5, 0.5, 0.5, 0.5]])
    none = np.zeros_like(sensed)
    for mode in ("calibrated", "interval-calibrated", "clip-calibrated"):
        y4 = plan_values(mode, x4, lower, np.where(seen, 0.0, 1.0), eps=EPS, sensed=none,
                         seen=seen)
        assert y4.tolist() == x4.tolist()


# six cells: seen free (0.1), undecided mean 0.3, proved free (0.02), proved wall (0.95),
# undecided mean 0.7 (a wall by xhat), and one no data touch (0.5): xhat, lower, upper, sensed
SIX = (np.array([[0.1, 0.3, 0.02, 0.95, 0.7, 0.5]]),
       np.array([[0.1, 0.0, 0.0, 0.9, 0.0, 0.0]]),
       np.array([[0.1, 1.0, 0.04, 1.0, 1.0, 1.0]]),
       np.array([[False, True, True, True, True, False]]))


def test_warn_never_prices_sensor_data_below_the_prior():
    x, lower, upper, sensed = SIX
    y = plan_values("warn", x, lower, upper, eps=EPS, sensed=sensed)
    assert y.tolist() == [[0.1, 0.5, 0.5, 0.95, 0.7, 0.5]]
    with pytest.raises(ValueError, match="sensed"):
        plan_values("warn", x, lower, upper, eps=EPS)
    # no Sensor data: the paper's prices
    assert plan_values("warn", x, lower, upper, eps=EPS,
                       sensed=np.zeros_like(sensed)).tolist() == x.tolist()


def test_proven_keeps_only_proved_walls():
    # the cells of the warn test: only the proved wall (lower 0.9 > eps) keeps its xhat
    x, lower, upper, sensed = SIX
    y = plan_values("proven", x, lower, upper, eps=EPS, sensed=sensed)
    assert y.tolist() == [[0.1, 0.5, 0.5, 0.95, 0.5, 0.5]]
    with pytest.raises(ValueError, match="sensed"):
        plan_values("proven", x, lower, upper, eps=EPS)


def test_majority_keeps_proved_walls_and_claims_most_of_whose_window_is_blocked():
    # the cells of the warn test, a seventh: an unproven wall by xhat (0.7) whose window has
    # at most 30 % free cells (free_share 0.3); the fifth's window may be 80 % free
    x, lower, upper, sensed = SIX
    x7 = np.append(x, [[0.7]], axis=1)
    lower7, upper7 = np.append(lower, [[0.0]], axis=1), np.append(upper, [[1.0]], axis=1)
    sensed7 = np.append(sensed, [[True]], axis=1)
    share = np.array([[1.0, 1.0, 1.0, 0.0, 0.8, 1.0, 0.3]])
    y = plan_values("majority", x7, lower7, upper7, eps=EPS, sensed=sensed7, free_share=share)
    # seen 0.1 and no-data 0.5 as the paper; undecided 0.3 and proved free 0.02 at the
    # prior (warn); proved wall kept; the claim on a window up to 80 % free at the prior;
    # the claim on a mostly blocked one kept
    assert y.tolist() == [[0.1, 0.5, 0.5, 0.95, 0.5, 0.5, 0.7]]
    # a share of exactly 1/2 is a majority
    half = np.array([[1.0, 1.0, 1.0, 1.0, 0.5, 1.0, 0.3]])
    assert plan_values("majority", x7, lower7, upper7, eps=EPS, sensed=sensed7,
                       free_share=half)[0, 4] == 0.7
    with pytest.raises(ValueError, match="free shares"):
        plan_values("majority", x, lower, upper, eps=EPS, sensed=sensed)


def test_calibrated_mean_is_capped_at_eps_and_defaults_to_the_prior():
    assert calibrated_mean(np.array([0.9, 0.9]), np.array([True, True]), eps=EPS) == EPS
    assert calibrated_mean(np.array([0.9]), np.array([False]), eps=EPS) == 0.5


def test_every_mode_is_a_valid_setting_and_others_are_refused():
    for mode in PLAN_ON:
        assert Params(plan_on=mode).plan_on == mode
    with pytest.raises(ConfigError, match="plan_on"):
        Params.from_mapping({"plan_on": "optimistic"}, source="t.toml")
    with pytest.raises(ConfigError, match="plan_on"):
        Params.from_mapping({"plan_on": 3}, source="t.toml")


def test_floor_lets_undecided_data_warn_but_not_lure():
    x = np.array([[0.1, 0.3, 0.7, 0.02, 0.95, 0.5]])
    lower = np.array([[0.1, 0.0, 0.0, 0.0, 0.9, 0.0]])
    upper = np.array([[0.1, 1.0, 1.0, 0.04, 1.0, 1.0]])
    y = plan_values("floor", x, lower, upper, eps=EPS)
    # seen 0.1 and proved free 0.02 / wall 0.95 keep xhat; the undecided 0.3 is raised
    # to the prior, the undecided 0.7 stays a warning; unknown stays the prior
    assert y.tolist() == [[0.1, 0.5, 0.7, 0.02, 0.95, 0.5]]


# -- checked (actor.plan_values.WallClaims) ---------------------------------------------
def test_wall_claims_belief_is_the_share_that_held_with_one_each_way_as_prior():
    from actor.plan_values import WallClaims

    c = WallClaims(4)
    assert c.believed  # (0 + 1) / (0 + 2) = 1/2
    for checked, right, believed in ((1, 0, False), (1, 1, True), (2, 1, True),
                                     (3, 1, False), (4, 2, True), (5, 2, False)):
        c.checked, c.right = checked, right
        assert c.believed is believed, (checked, right)


def test_wall_claims_count_each_first_sight_of_a_claimed_cell_once():
    from actor.plan_values import WallClaims

    c = WallClaims(6)
    c.claimed[[1, 2, 3, 4]] = True
    unseen = np.array([True, True, True, False, True, True])
    # cells 1 (blocked), 2 (free, listed twice), 3 (already seen: no check), 5 (no claim)
    c.check(np.array([1, 2, 2, 3, 5]), np.array([0.9, 0.1, 0.1, 1.0, 1.0]), unseen, eps=0.5)
    assert (c.checked, c.right) == (2, 1)
    assert c.claimed.tolist() == [False, False, False, False, True, False]


def test_checked_values_are_warns_while_believed_else_claims_at_the_prior():
    from actor.plan_values import PRIOR_MEAN, WallClaims, plan_values

    eps = 0.5
    xhat = np.array([[0.9, 0.9, 0.2, 0.6]])
    lower = np.array([[0.0, 0.8, 0.0, 0.0]])  # cell 1: a proved wall
    upper = np.ones((1, 4))
    sensed = np.array([[True, True, True, False]])
    warn = plan_values("warn", xhat, lower, upper, eps=eps, sensed=sensed,
                       seen=np.zeros((1, 4), bool))
    assert warn.tolist() == [[0.9, 0.9, 0.5, 0.6]]
    c = WallClaims(4)
    assert c.values(warn, xhat, lower, sensed, eps=eps).tolist() == warn.tolist()
    assert c.claimed.tolist() == [True, False, False, False]  # only cell 0: unproved, sensed
    c.checked = 1  # one wrong claim: (0 + 1) / (1 + 2) < 1/2
    assert c.values(warn, xhat, lower, sensed, eps=eps).tolist() == [
        [PRIOR_MEAN, 0.9, 0.5, 0.6]]


def test_the_actors_free_shares_are_the_least_bound_of_every_abstraction_added():
    from actor.node import ActorLogic
    from common.codebook import default_codebook
    from common.codec import PayloadFormat
    from common.uncertainty import free_share_bound
    from tests.reference_decoder import random_partition, smooth_map, window_abstraction

    rng = np.random.default_rng(7)
    shape = (12, 12)
    truth = smooth_map(rng, shape).ravel()
    p = Params(start=(0, 0), goal=(11, 11), plan_on="majority")
    actor = ActorLogic(params=p, codebook=default_codebook(), fmt=PayloadFormat.from_params(p),
                       map_shape=shape, selection=None)
    added = []
    for batch in range(3):  # taken in between calls, as rounds close
        for _ in range(2):
            centre = (int(rng.integers(3, 9)), int(rng.integers(3, 9)))
            ab = window_abstraction(truth, shape, centre, random_partition(rng),
                                    variance=bool(rng.integers(2)))
            actor.decoder.add(ab)
            added.append(ab)
        got = actor.free_share()
        want = np.ones(truth.size)  # the slow form: every cell against every member bound
        for ab in added:
            cells, q = free_share_bound(ab, p.eps)
            for c, qc in zip(cells, q, strict=True):
                # without the variance a mean above eps stands: its bound is 0
                qc = 0.0 if ab.variance is None and qc < 1.0 else qc
                want[c] = min(want[c], qc)
        assert np.array_equal(got.reshape(-1), want), batch
    assert {ab.variance is None for ab in added} == {True, False}  # both kinds were tried


def test_majority_lets_a_mean_sent_without_the_variance_stand():
    # AS sends means only: nothing tests a mean above eps, so its claim stands (bound 0),
    # where the box's spread bound would have dropped it (0.7: q = 0.21 / (0.21 + 0.04))
    from actor.node import ActorLogic
    from common.codebook import default_codebook
    from common.codec import PayloadFormat
    from common.constraints import Abstraction
    from common.uncertainty import free_share_bound

    p = Params(start=(0, 0), goal=(1, 3), plan_on="majority")
    actor = ActorLogic(params=p, codebook=default_codebook(), fmt=PayloadFormat.from_params(p),
                       map_shape=(2, 4), selection=None)
    ab = Abstraction(theta=0, cells=np.arange(8), group=np.array([0, 0, 0, 0, 1, 1, 1, 1]),
                     mean=[0.7, 0.4], variance=None)
    assert free_share_bound(ab, p.eps)[1][0] == pytest.approx(0.21 / (0.21 + 0.199 ** 2))
    actor.decoder.add(ab)
    assert actor.free_share().tolist() == [[0.0] * 4, [1.0] * 4]


def test_majority_strict_tests_a_mean_sent_without_the_variance_by_the_box():
    from actor.node import ActorLogic
    from common.codebook import default_codebook
    from common.codec import PayloadFormat
    from common.constraints import Abstraction

    p = Params(start=(0, 0), goal=(1, 3), plan_on="majority-strict")
    actor = ActorLogic(params=p, codebook=default_codebook(), fmt=PayloadFormat.from_params(p),
                       map_shape=(2, 4), selection=None)
    # 0.7 over 4 cells: V <= 0.21, k = 0.199: q = 0.84, no majority; 0.9: q = 0.36
    actor.decoder.add(Abstraction(theta=0, cells=np.arange(8),
                                  group=np.array([0, 0, 0, 0, 1, 1, 1, 1]),
                                  mean=[0.7, 0.9], variance=None))
    q = actor.free_share()
    assert q[0].tolist() == pytest.approx([0.21 / (0.21 + 0.199 ** 2)] * 4)
    assert q[1].tolist() == pytest.approx([0.09 / (0.09 + 0.399 ** 2)] * 4)
    assert q[0, 0] > 0.5 > q[1, 0]

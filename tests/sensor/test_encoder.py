"""The encoder, Eq. (encoder): scores against an independent recomputation, and limiting cases."""

from __future__ import annotations

import numpy as np
import pytest

from common.codebook import default_codebook
from common.codec import PayloadFormat, decode_message, to_abstraction
from common.constraints import Abstraction, ConstraintSet
from common.grid import window_indices
from common.params import Params
from common.uncertainty import uncertainty_bound
from sensor.encoder import Encoder
from tests.reference_decoder import reference_decode

SHAPE = (16, 16)
CB = default_codebook()


def world(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    v = rng.uniform(0.0, 0.45, SHAPE)
    v[rng.uniform(size=SHAPE) < 0.25] = 1.0
    return v


def encoder(params: Params, *, prune: bool = False) -> Encoder:
    """The exhaustive encoder by default: these tests read every candidate's score."""
    return Encoder(sensor_id=3, params=params, codebook=CB,
                   fmt=PayloadFormat.from_params(params), map_shape=SHAPE, prune=prune)


def window(values: np.ndarray, center) -> np.ndarray:
    return values.reshape(-1)[window_indices(center, (7, 7), SHAPE)]


def run_steps(enc: Encoder, values, centers, weights):
    for t, c in enumerate(centers):
        enc.observe(c, window(values, c))
        enc.commit(enc.choose(c, window(values, c), weights, t).abstraction)


def independent_candidate(win: np.ndarray, theta: int, center, bits: int) -> Abstraction:
    """Template ``theta`` on the window, written out here: group means and Eq. (variance),
    each rounded to the nearest of ``2**bits`` levels (means on [0, 1], variances on
    [0, 1/4]), with half-step tolerances as the Actor decodes them."""
    cells = window_indices(center, (7, 7), SHAPE)
    groups = CB.template(theta).groups
    mean_step, var_step = 1 / (2**bits - 1), 0.25 / (2**bits - 1)
    means = np.array([win[list(g)].mean() for g in groups])
    variances = np.array([np.mean((win[list(g)] - m) ** 2) for g, m in zip(groups, means,
                                                                            strict=True)])
    return Abstraction(
        theta=theta,
        cells=np.concatenate([cells[list(g)] for g in groups]),
        group=np.concatenate([np.full(len(g), i) for i, g in enumerate(groups)]),
        mean=np.round(means / mean_step) * mean_step,
        variance=np.round(variances / var_step) * var_step,
        mean_tol=mean_step / 2 * (1 + 1e-9) + 4 * np.finfo(float).eps,
        var_tol=var_step / 2 * (1 + 1e-9) + np.finfo(float).eps,
    )


def test_scores_match_a_direct_recomputation() -> None:
    """J(theta) = beta D + (1-beta) H + 0.05 k (Eq. encoder), recomputed independently: the
    candidate written out in the test, decoded by the slow cvxpy model of Eq. (decod_paper)
    over the Sensor's history, and H from Eq. (bounds)."""
    p = Params()
    values = world(1)
    W = np.random.default_rng(2).uniform(0, 1, SHAPE)
    enc = encoder(p)
    run_steps(enc, values, [(5, 5), (5, 6), (6, 6)], W)
    center = (7, 6)
    win = window(values, center)
    enc.observe(center, win)
    choice = enc.choose(center, win, W, 3)
    seen = ~np.isnan(enc.observed)
    w = W.reshape(-1)
    for theta in CB.thetas:
        cand = independent_candidate(win, theta, center, p.n_m // 2)
        _, ours = enc.candidate(theta, center, win, 3)
        np.testing.assert_array_equal(ours.cells, cand.cells)
        np.testing.assert_allclose(ours.mean, cand.mean, atol=1e-12)
        np.testing.assert_allclose(ours.variance, cand.variance, atol=1e-12)
        assert ours.mean_tol == pytest.approx(cand.mean_tol, rel=1e-6)
        assert ours.var_tol == pytest.approx(cand.var_tol, rel=1e-6)
        cs = ConstraintSet(SHAPE[0] * SHAPE[1])
        for ab in enc.decoder.constraint_set.abstractions:
            cs.add(ab)
        cs.add(cand)
        xhat, status = reference_decode(cs)
        assert status in ("optimal", "optimal_inaccurate"), (theta, status)
        D = np.sum((w[seen] * (enc.observed[seen] - xhat[seen])) ** 2)
        H = np.sum((w * uncertainty_bound(cs)) ** 2)
        J = p.beta * D + (1 - p.beta) * H + 0.05 * CB.template(theta).k
        assert choice.scores[theta] == pytest.approx(J, abs=1e-7)
    assert choice.theta == min(choice.scores, key=lambda k: (choice.scores[k], k))


def test_no_weight_means_the_cheapest_template() -> None:
    """W = 0: D = H = 0, so J = lambda(theta) and the 1-cell mean (theta = 10) wins."""
    enc = encoder(Params())
    c = (8, 8)
    choice = enc.choose(c, window(world(), c), np.zeros(SHAPE), 0)
    assert choice.theta == 10
    assert choice.scores[10] == pytest.approx(0.05)
    assert choice.scores[1] == pytest.approx(0.05 * 49)


def test_free_bits_and_only_distortion_pick_full_resolution() -> None:
    """beta = 1, lambda = 0: full resolution reconstructs the window up to quantisation.

    Each cell's mean is sent to within half a step ``tol``; the relaxed decoder
    may sit anywhere in [o - tol, o + tol], so |x - xhat| <= 2 tol and
    D <= 49 (2 tol)^2 (about 3e-6 at 12 bits), far below any coarser template.
    """
    enc = encoder(Params(beta=1.0, lambda_per_cell=0.0))
    tol = enc.fmt.mean_quantiser.tolerance
    c = (8, 8)
    win = window(world(3), c)
    enc.observe(c, win)
    choice = enc.choose(c, win, np.ones(SHAPE), 0)
    assert choice.theta == 1 and 0.0 <= choice.scores[1] <= 49 * (2 * tol) ** 2
    assert min(v for k, v in choice.scores.items() if k != 1) > 1e-3


@pytest.mark.parametrize("prune", [False, True])
def test_ties_go_to_the_smallest_theta(prune: bool) -> None:
    """W = 0 and lambda = 0: every J is exactly 0, and the smallest theta wins (pruning
    cannot skip a candidate that could tie)."""
    enc = encoder(Params(lambda_per_cell=0.0), prune=prune)
    c = (8, 8)
    choice = enc.choose(c, window(world(5), c), np.zeros(SHAPE), 0)
    assert set(choice.scores.values()) == {0.0} and choice.pruned == ()
    assert choice.theta == 1


def test_the_payload_decodes_to_the_abstraction_the_sensor_predicted() -> None:
    p = Params()
    fmt = PayloadFormat.from_params(p)
    enc = encoder(p)
    c = (6, 9)
    win = window(world(4), c)
    enc.observe(c, win)
    choice = enc.choose(c, win, np.ones(SHAPE), 5)
    msg = decode_message(choice.payload, CB, fmt, SHAPE)
    got = to_abstraction(msg, CB, fmt, SHAPE)
    assert (msg.sensor_id, msg.t, msg.position, msg.theta) == (3, 5, c, choice.theta)
    np.testing.assert_array_equal(got.cells, choice.abstraction.cells)
    np.testing.assert_array_equal(got.mean, choice.abstraction.mean)
    np.testing.assert_array_equal(got.variance, choice.abstraction.variance)
    assert choice.body_bits == 4 + 24 * CB.template(choice.theta).k


# -- pruning (exact) ---------------------------------------------------------------------


def test_pruning_with_no_weight_decodes_only_the_cheapest_template() -> None:
    """W = 0: J = lambda exactly, so after theta = 10 (J = 0.05) every bound
    lambda(theta) >= 0.2 exceeds it and nothing else is decoded."""
    enc = encoder(Params(), prune=True)
    c = (8, 8)
    choice = enc.choose(c, window(world(), c), np.zeros(SHAPE), 0)
    assert choice.theta == 10 and choice.scores == {10: pytest.approx(0.05)}
    assert choice.pruned == tuple(th for th in CB.thetas if th != 10)


def test_changed_cells_bound_what_a_candidate_changes() -> None:
    """Outside changed_cells, decode_with and uncertainty_bound_with equal the set's own
    decode bit for bit (what the pruning bound assumes)."""
    p = Params()
    values = world(4)
    enc = encoder(p)
    run_steps(enc, values, [(4, 4), (5, 5), (9, 9), (10, 10)], np.ones(SHAPE))
    base_x = enc.decoder.decode().xhat
    base_h = enc.decoder.uncertainty_bound()
    for center in [(5, 6), (11, 11), (8, 8)]:
        win = window(values, center)
        for theta in CB.thetas:
            _, ab = enc.candidate(theta, center, win, 4)
            out = np.ones(base_x.size, dtype=bool)
            changed = enc.decoder.changed_cells(ab)
            out[changed] = False
            assert set(ab.cells) <= set(changed)
            assert np.array_equal(enc.decoder.decode_with(ab).xhat[out], base_x[out])
            assert np.array_equal(enc.decoder.uncertainty_bound_with(ab)[out], base_h[out])


@pytest.mark.parametrize("seed", range(6))
def test_pruned_choices_equal_the_exhaustive_search(seed: int) -> None:
    """Two encoders, pruned and exhaustive, along the same random flight and weights
    (path-like: near one row, zero elsewhere): the same theta and payload every step,
    and the pruned one decodes fewer candidates."""
    rng = np.random.default_rng(40 + seed)
    values = world(seed)
    rows = np.arange(SHAPE[0])[:, None]
    W = np.exp(-((rows - rng.integers(3, 13)) ** 2) / 3.33) * np.ones(SHAPE)
    p = Params(beta=float(rng.choice([0.5, 0.9])),
               lambda_per_cell=float(rng.choice([0.005, 0.05])))
    a, b = encoder(p, prune=True), encoder(p, prune=False)
    center = (int(rng.integers(3, 13)), int(rng.integers(3, 13)))
    decoded = 0
    for t in range(10):
        win = window(values, center)
        ca, cb = [e.observe(center, win) or e.choose(center, win, W, t) for e in (a, b)]
        assert (ca.theta, ca.payload) == (cb.theta, cb.payload), t
        assert ca.scores[ca.theta] == cb.scores[cb.theta]
        assert set(ca.scores) | set(ca.pruned) == set(CB.thetas)
        # the bound holds for every candidate, and whatever was pruned was beaten by it
        for theta, score in cb.scores.items():
            assert cb.bounds[theta] <= score + 1e-12 * max(1.0, score), (t, theta)
            assert ca.bounds[theta] == cb.bounds[theta]
        assert all(ca.bounds[th] > ca.scores[ca.theta] for th in ca.pruned)
        decoded += len(ca.scores)
        for e, c in ((a, ca), (b, cb)):
            e.commit(c.abstraction)
        step = rng.integers(-1, 2, size=2)
        center = (int(np.clip(center[0] + step[0], 3, 12)),
                  int(np.clip(center[1] + step[1], 3, 12)))
    assert decoded < 10 * len(CB.thetas)

"""The encoder, Eq. (encoder): scores against an independent recomputation, and limiting cases."""

from __future__ import annotations

import numpy as np
import pytest

from common.codebook import default_codebook
from common.codec import PayloadFormat, decode_message, to_abstraction
from common.constraints import ConstraintSet
from common.decoder import decode
from common.grid import window_indices
from common.params import Params
from common.uncertainty import uncertainty_bound
from sensor.encoder import Encoder

SHAPE = (16, 16)
CB = default_codebook()


def world(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    v = rng.uniform(0.0, 0.45, SHAPE)
    v[rng.uniform(size=SHAPE) < 0.25] = 1.0
    return v


def encoder(params: Params) -> Encoder:
    return Encoder(sensor_id=3, params=params, codebook=CB,
                   fmt=PayloadFormat.from_params(params), map_shape=SHAPE)


def window(values: np.ndarray, center) -> np.ndarray:
    return values.reshape(-1)[window_indices(center, (7, 7), SHAPE)]


def run_steps(enc: Encoder, values, centers, weights):
    for t, c in enumerate(centers):
        enc.observe(c, window(values, c))
        enc.commit(enc.choose(c, window(values, c), weights, t).abstraction)


def test_scores_match_a_direct_recomputation() -> None:
    """J(theta) = beta D + (1-beta) H + 0.05 k, recomputed with decode() and uncertainty_bound()."""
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
        _, cand = enc.candidate(theta, center, win, 3)
        cs = ConstraintSet(SHAPE[0] * SHAPE[1])
        for ab in enc.decoder.constraint_set.abstractions:
            cs.add(ab)
        cs.add(cand)
        xhat = decode(cs).xhat
        D = np.sum((w[seen] * (enc.observed[seen] - xhat[seen])) ** 2)
        H = np.sum((w * uncertainty_bound(cs)) ** 2)
        J = p.beta * D + (1 - p.beta) * H + 0.05 * CB.template(theta).k
        assert choice.scores[theta] == pytest.approx(J, abs=1e-6)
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


def test_ties_go_to_the_smallest_theta() -> None:
    """W = 0 and lambda = 0: every J is exactly 0, and the smallest theta wins."""
    enc = encoder(Params(lambda_per_cell=0.0))
    c = (8, 8)
    choice = enc.choose(c, window(world(5), c), np.zeros(SHAPE), 0)
    assert set(choice.scores.values()) == {0.0}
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

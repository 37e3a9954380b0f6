"""Path weights (Eq. path_weights) and the task-driven reward R_t = W_t o h_t (Eq. reward)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import common.weights as weights_mod
from common.errors import TdeError
from common.weights import WeightsError, path_weights, task_driven_reward

E = math.exp


def slow_weights(path, shape, v):
    """Independent formulation: loops over cells and nodes, ties to the largest index."""
    H, W = shape
    out = np.zeros(shape)
    if not path:
        return out
    for r in range(H):
        for c in range(W):
            best_d, best_k = math.inf, -1
            for k, (pr, pc) in enumerate(path):
                d = math.hypot(r - pr, c - pc)
                if d <= best_d:  # "<=": a later node at the same distance wins
                    best_d, best_k = d, k
            out[r, c] = (best_k + 1) / len(path) * E(-(best_d**2) / (2 * v))
    return out


def test_3x3_by_hand() -> None:
    # Path (0,0) -> (0,1) -> (1,1), |pi*| = 3, v = 1 so w = (|pi_d| / 3) exp(-d^2 / 2).
    got = path_weights([(0, 0), (0, 1), (1, 1)], (3, 3), v=1.0)
    want = np.array(
        [
            # (0,0): on node 0 -> 1/3; (0,1): node 1 -> 2/3; (0,2): nearest (0,1), d^2 = 1.
            [1 / 3, 2 / 3, 2 / 3 * E(-0.5)],
            # (1,0): d^2 = 1 to node 0 AND node 2: the tie goes to node 2 (nearest the goal).
            [E(-0.5), 1.0, E(-0.5)],
            # (2,0), (2,2): nearest (1,1) with d^2 = 2; (2,1): d^2 = 1.
            [E(-1.0), E(-0.5), E(-1.0)],
        ]
    )
    np.testing.assert_allclose(got, want, rtol=1e-15, atol=0)


def test_4x4_by_hand_with_paper_v() -> None:
    # Straight path down column 0, v = 3.33: w(r, c) = ((r + 1) / 4) exp(-c^2 / 6.66).
    path = [(0, 0), (1, 0), (2, 0), (3, 0)]
    got = path_weights(path, (4, 4), v=3.33)
    r, c = np.indices((4, 4))
    np.testing.assert_allclose(got, (r + 1) / 4 * np.exp(-(c**2) / 6.66), rtol=1e-15)
    assert got[3, 0] == 1.0 and got[0, 0] == 0.25


def test_empty_path_gives_zero_weights() -> None:
    got = path_weights([], (3, 5), v=3.33)
    assert got.shape == (3, 5) and not got.any()


def test_single_node_path_is_a_gaussian() -> None:
    got = path_weights([(2, 1)], (4, 3), v=2.0)
    r, c = np.indices((4, 3))
    np.testing.assert_allclose(got, np.exp(-((r - 2) ** 2 + (c - 1) ** 2) / 4.0), rtol=1e-15)


def test_repeated_node_takes_its_later_position() -> None:
    # (0,0) appears at index 0 and 2: its weight uses |pi_d| = 3 of |pi*| = 3.
    got = path_weights([(0, 0), (0, 1), (0, 0)], (1, 3), v=1.0)
    np.testing.assert_allclose(got, [[1.0, 2 / 3, 2 / 3 * E(-0.5)]], rtol=1e-15)


@pytest.mark.parametrize("seed", range(8))
def test_matches_slow_formulation(seed: int, monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(seed)
    H, W = (int(s) for s in rng.integers(1, 12, size=2))
    n = int(rng.integers(1, 15))
    path = [(int(rng.integers(H)), int(rng.integers(W))) for _ in range(n)]
    v = float(rng.uniform(0.3, 6.0))
    want = slow_weights(path, (H, W), v)
    np.testing.assert_allclose(path_weights(path, (H, W), v=v), want, rtol=1e-13, atol=0)
    # Same result when the distance matrix is split into many small chunks.
    monkeypatch.setattr(weights_mod, "_CHUNK_PAIRS", 7)
    np.testing.assert_allclose(path_weights(path, (H, W), v=v), want, rtol=1e-13, atol=0)


@settings(derandomize=True, deadline=None, max_examples=60)
@given(
    st.lists(st.tuples(st.integers(0, 7), st.integers(0, 9)), min_size=1, max_size=12, unique=True),
    st.floats(0.1, 10.0),
)
def test_nodes_carry_their_path_fraction(path, v) -> None:
    w = path_weights(path, (8, 10), v=v)
    for k, node in enumerate(path):
        assert w[node] == pytest.approx((k + 1) / len(path), rel=1e-15)
    assert w.max() == 1.0 and w.min() > 0.0 and w.max() == w[path[-1]]


def test_large_map_is_vectorised() -> None:
    path = [(r, 100) for r in range(256)]
    w = path_weights(path, (256, 256), v=3.33)
    assert w[255, 100] == 1.0
    assert w[0, 95] == pytest.approx(1 / 256 * E(-25 / 6.66), rel=1e-14)
    assert w[0, 95] < w[255, 95]  # same distance, later node: the goal side weighs more


def test_bad_input_raises_typed_errors() -> None:
    with pytest.raises(WeightsError, match=r"path\[1\] \(3, 0\) is off the 3x3 map"):
        path_weights([(0, 0), (3, 0)], (3, 3), v=1.0)
    with pytest.raises(WeightsError, match=r"path\[0\]"):
        path_weights([(-1, 0)], (3, 3), v=1.0)
    with pytest.raises(WeightsError, match="integer"):
        path_weights([(0.5, 0)], (3, 3), v=1.0)
    with pytest.raises(WeightsError, match="integer"):
        path_weights([(0, 0), (1,)], (3, 3), v=1.0)
    for v in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(WeightsError, match="width v"):
            path_weights([(0, 0)], (3, 3), v=v)
    with pytest.raises(WeightsError, match="shape"):
        path_weights([(0, 0)], (0, 3), v=1.0)
    assert issubclass(WeightsError, TdeError)


# -- Eq. (reward) ---------------------------------------------------------------


def test_reward_is_the_hadamard_product() -> None:
    w = np.array([[1.0, 0.5], [0.0, 0.25]])
    h = np.array([[0.2, 0.4], [0.9, 0.8]])
    want = np.array([[0.2, 0.2], [0.0, 0.2]])
    np.testing.assert_allclose(task_driven_reward(w, h), want, rtol=1e-15)
    # h may come flat in row-major order (as uncertainty_bound returns it).
    np.testing.assert_allclose(task_driven_reward(w, h.ravel()), want, rtol=1e-15)


def test_reward_rejects_mismatched_or_non_finite_input() -> None:
    w = np.ones((2, 3))
    with pytest.raises(WeightsError, match="shape"):
        task_driven_reward(w, np.ones((3, 2)))
    with pytest.raises(WeightsError, match="shape"):
        task_driven_reward(w, np.ones(5))
    with pytest.raises(WeightsError, match="finite"):
        task_driven_reward(w, np.full((2, 3), np.nan))
    with pytest.raises(WeightsError, match=r"\(H, W\)"):
        task_driven_reward(np.ones(6), np.ones(6))

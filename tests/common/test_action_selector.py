"""Sensor Action Selector: Algorithm 1, Eqs. (reward_MDP) and (value_function)."""

from __future__ import annotations

import numpy as np
import pytest

from common.action_selector import (
    ActionSelectorError,
    SensorAction,
    build_sensor_mdp,
    neighbourhood_states,
    select_sensor_actions,
    sensor_action_selector,
    valid_sensor_position,
    value_iteration,
    view_rewards,
)
from common.errors import TdeError
from common.params import Params
from common.weights import path_weights, task_driven_reward
from tests.common.mdp_helpers import policy_iteration

S = SensorAction
G = 0.9


def slow_select(R, positions, *, ell, gamma, view, greedy=False):
    """Independent Algorithm 1: dicts and loops, direct window sums, policy iteration."""
    H, W = R.shape
    half = view // 2
    claimed: set[tuple[int, int]] = set()
    out = []
    for r0, c0 in positions:
        states = [
            (r, c)
            for r in range(r0 - ell, r0 + ell + 1)
            for c in range(c0 - ell, c0 + ell + 1)
            if half <= r < H - half and half <= c < W - half
        ]
        idx = {s: i for i, s in enumerate(states)}
        rew = np.array(
            [
                0.0
                if s in claimed
                else R[s[0] - half : s[0] + half + 1, s[1] - half : s[1] + half + 1].sum()
                for s in states
            ]
        )
        deltas = [(0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)]
        T = np.array(
            [[idx.get((r + dr, c + dc), idx[r, c]) for dr, dc in deltas] for r, c in states]
        )
        score = rew if greedy else policy_iteration(rew, T, gamma)
        q = score[T[idx[r0, c0]]]
        out.append(SensorAction(int(np.argmax(q))))
        claimed |= set(states)
    return out


# -- actions, states, rewards -----------------------------------------------------


def test_action_order_and_deltas() -> None:
    assert [int(a) for a in S] == [0, 1, 2, 3, 4]
    assert [a.delta for a in S] == [(0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)]


def test_valid_sensor_position_is_the_view_fitting_on_the_map() -> None:
    # 7x7 view on a 10 x 12 map: centres rows 3..6, cols 3..8.
    assert valid_sensor_position((3, 3), (10, 12))
    assert valid_sensor_position((6, 8), (10, 12))
    assert not valid_sensor_position((2, 3), (10, 12))
    assert not valid_sensor_position((7, 3), (10, 12))
    assert not valid_sensor_position((3, 9), (10, 12))
    assert valid_sensor_position((0, 0), (1, 1), view=1)


def test_neighbourhood_is_the_chebyshev_square_cut_to_valid_cells() -> None:
    states = neighbourhood_states((5, 5), 2, (20, 20), 7)
    want = [(r, c) for r in range(3, 8) for c in range(3, 8)]  # 25 states, corners included
    assert [tuple(s) for s in states.tolist()] == want
    # Near the map corner the square is cut to rows/cols >= 3 (the 7x7 view must fit).
    states = neighbourhood_states((3, 4), 2, (20, 20), 7)
    assert [tuple(s) for s in states.tolist()] == [(r, c) for r in range(3, 6) for c in range(3, 7)]
    assert neighbourhood_states((5, 5), 0, (20, 20), 7).tolist() == [[5, 5]]


@pytest.mark.parametrize("view", [1, 3, 7])
def test_view_rewards_match_direct_window_sums(view: int) -> None:
    rng = np.random.default_rng(view)
    R = rng.random((9, 11))
    got = view_rewards(R, view)
    half = view // 2
    for r in range(9):
        for c in range(11):
            if half <= r < 9 - half and half <= c < 11 - half:
                want = R[r - half : r + half + 1, c - half : c + half + 1].sum()
                assert got[r, c] == pytest.approx(want, rel=1e-12)
            else:
                assert np.isnan(got[r, c])


def test_view_rewards_on_a_map_smaller_than_the_view() -> None:
    assert np.isnan(view_rewards(np.ones((5, 9)), 7)).all()


# -- value iteration ----------------------------------------------------------------


def test_single_state_is_a_geometric_series() -> None:
    V = value_iteration(np.array([2.0]), np.array([[0, 0]]), gamma=G, tol=1e-12)
    assert V[0] == pytest.approx(2.0 / (1 - G), abs=G * 1e-12 / (1 - G))


def test_hand_worked_mdp_with_one_rewarding_state() -> None:
    # 9x9 map, view 3, Sensor at (4,4), l = 1: states rows 3..5, cols 3..5. R has a single 1
    # at (2,2), inside the 3x3 view of state (3,3) only. So R~ = 1 at (3,3), 0 elsewhere, and
    # V(s) = gamma^m / (1 - gamma) with m the number of moves from s to (3,3) (Manhattan).
    R = np.zeros((9, 9))
    R[2, 2] = 1.0
    mdp = build_sensor_mdp(
        view_rewards(R, 3), (4, 4), ell=1, view=3, claimed=np.zeros((9, 9), bool)
    )
    states = [tuple(s) for s in mdp.states.tolist()]
    assert states == [(r, c) for r in range(3, 6) for c in range(3, 6)]
    np.testing.assert_array_equal(mdp.rewards, [1.0 if s == (3, 3) else 0.0 for s in states])
    tol = 1e-10
    V = value_iteration(mdp.rewards, mdp.transitions, gamma=G, tol=tol)
    want = [G ** (abs(r - 3) + abs(c - 3)) / (1 - G) for r, c in states]
    np.testing.assert_allclose(V, want, rtol=0, atol=G * tol / (1 - G))
    assert V[states.index((3, 3))] == pytest.approx(10.0, abs=1e-8)
    assert V[states.index((5, 5))] == pytest.approx(6.561, abs=1e-8)  # 0.9^4 * 10
    # UP -> (3,4) and LEFT -> (4,3) both have value 9: the tie goes to UP (fixed order).
    assert select_sensor_actions(R, [(4, 4)], ell=1, gamma=G, tol=tol, view=3) == [S.UP]


def test_stopping_rule_bounds_the_error() -> None:
    rng = np.random.default_rng(3)
    r = rng.random(30)
    T = rng.integers(0, 30, size=(30, 5))
    V_star = policy_iteration(r, T, G)
    for tol in (1e-2, 1e-5, 1e-9):
        V = value_iteration(r, T, gamma=G, tol=tol)
        assert np.max(np.abs(V - V_star)) <= G * tol / (1 - G) + 1e-12


@pytest.mark.parametrize("seed", range(10))
def test_value_iteration_matches_policy_iteration(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(1, 40)), int(rng.integers(1, 6))
    r = rng.normal(size=n)
    T = rng.integers(0, n, size=(n, m))
    gamma = float(rng.uniform(0.1, 0.95))
    V = value_iteration(r, T, gamma=gamma, tol=1e-11)
    np.testing.assert_allclose(V, policy_iteration(r, T, gamma), rtol=0, atol=1e-9)


def test_value_iteration_handles_zero_rewards_and_no_states() -> None:
    np.testing.assert_array_equal(
        value_iteration(np.zeros(4), np.zeros((4, 5), int), gamma=G, tol=1e-6), 0
    )
    assert value_iteration(np.zeros(0), np.zeros((0, 5), int), gamma=G, tol=1e-6).shape == (0,)


# -- Algorithm 1: edges, ties, Overlapping, greedy -------------------------------------


def test_edge_rule_neighbourhood_and_map_edges_keep_the_sensor_in_place() -> None:
    # 10x10 map, 7x7 view: valid cells rows/cols 3..6. Sensor at (3,3), l = 2.
    rmap = view_rewards(np.zeros((10, 10)), 7)
    mdp = build_sensor_mdp(rmap, (3, 3), ell=2, view=7, claimed=np.zeros((10, 10), bool))
    states = [tuple(s) for s in mdp.states.tolist()]
    assert states == [(r, c) for r in range(3, 6) for c in range(3, 6)]
    at = states.index
    T = mdp.transitions
    # Map edge: UP and LEFT from (3,3) would leave the valid area.
    assert T[at((3, 3))].tolist() == [at((3, 3)), at((3, 3)), at((4, 3)), at((3, 3)), at((3, 4))]
    # Neighbourhood edge: DOWN and RIGHT from (5,5) would leave the square (still valid cells).
    assert T[at((5, 5))].tolist() == [at((5, 5)), at((4, 5)), at((5, 5)), at((5, 4)), at((5, 5))]
    # Slow check of every transition.
    for i, (r, c) in enumerate(states):
        for a in S:
            nxt = (r + a.delta[0], c + a.delta[1])
            assert T[i, a] == (at(nxt) if nxt in states else i)


def test_sensor_at_the_map_edge_does_not_leave_it() -> None:
    # Reward beyond the map edge side cannot pull the Sensor off the valid area.
    R = np.zeros((10, 10))
    R[0:3, :] = 1.0  # rows above the Sensor's valid area: every valid window of row 3 sees them
    assert select_sensor_actions(R, [(3, 5)], ell=1, gamma=G, tol=1e-9) == [S.STAY]
    assert select_sensor_actions(R, [(4, 5)], ell=1, gamma=G, tol=1e-9) == [S.UP]


@pytest.mark.parametrize(
    ("cells", "want"),
    [
        ([], S.STAY),
        ([(3, 4), (5, 4)], S.UP),
        ([(4, 3), (4, 5)], S.LEFT),
        ([(5, 4), (4, 5)], S.DOWN),
    ],
)
@pytest.mark.parametrize("greedy", [False, True])
def test_ties_follow_the_fixed_order(cells, want, greedy: bool) -> None:
    R = np.zeros((9, 9))
    for cell in cells:
        R[cell] = 1.0
    assert select_sensor_actions(R, [(4, 4)], ell=1, gamma=G, tol=1e-9, view=1, greedy=greedy) == [
        want
    ]


def overlap_reward() -> np.ndarray:
    # 9 x 12 map, view 3. R = 1 at (4,4): the states in cols 3..5 see it. R = 0.5 at (4,8):
    # the states in cols 7..9 see it.
    R = np.zeros((9, 12))
    R[4, 4] = 1.0
    R[4, 8] = 0.5
    return R


def test_overlapping_zeroes_the_states_of_earlier_sensors() -> None:
    R = overlap_reward()
    rmap = view_rewards(R, 3)
    claimed = np.zeros(R.shape, bool)
    first = build_sensor_mdp(rmap, (4, 4), ell=1, view=3, claimed=claimed)
    claimed[first.states[:, 0], first.states[:, 1]] = True
    second = build_sensor_mdp(rmap, (4, 6), ell=1, view=3, claimed=claimed)
    for (r, c), rew in zip(second.states.tolist(), second.rewards, strict=True):
        assert rew == (0.0 if c == 5 else rmap[r, c])  # col 5 is shared with the first Sensor
    assert rmap[4, 5] == 1.0 and rmap[4, 7] == 0.5


@pytest.mark.parametrize("greedy", [False, True])
def test_overlapping_changes_the_later_sensors_choice(greedy: bool) -> None:
    R = overlap_reward()
    kw = dict(ell=1, gamma=G, tol=1e-9, view=3, greedy=greedy)
    # Alone at (4,6), the Sensor goes LEFT towards the reward of 1 in col 5 (V 10 vs 5).
    assert select_sensor_actions(R, [(4, 6)], **kw) == [S.LEFT]
    # After a Sensor at (4,4), whose square covers col 5, it goes RIGHT to the 0.5.
    assert select_sensor_actions(R, [(4, 4), (4, 6)], **kw) == [S.STAY, S.RIGHT]
    # Order matters: listed first, it goes LEFT and the other keeps cols 3..4 (reward 1).
    assert select_sensor_actions(R, [(4, 6), (4, 4)], **kw) == [S.LEFT, S.STAY]
    # Two Sensors on the same cell: the second sees no reward at all.
    assert select_sensor_actions(R, [(4, 6), (4, 6)], **kw) == [S.LEFT, S.STAY]


def test_greedy_is_myopic_where_the_mdp_is_not() -> None:
    # view 1, l = 2, Sensor at (4,4): a small reward one step LEFT, a big one two steps RIGHT.
    R = np.zeros((9, 9))
    R[4, 3] = 0.1
    R[4, 6] = 1.0
    kw = dict(ell=2, gamma=G, tol=1e-9, view=1)
    assert select_sensor_actions(R, [(4, 4)], greedy=True, **kw) == [S.LEFT]  # 0.1 > 0
    # MDP: V(4,5) = 0.9 * 10 = 9 > V(4,3) (at most 0.1 + 0.9^3 * 10 = 7.39).
    assert select_sensor_actions(R, [(4, 4)], greedy=False, **kw) == [S.RIGHT]


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("greedy", [False, True])
def test_matches_a_slow_algorithm_1(seed: int, greedy: bool) -> None:
    rng = np.random.default_rng(seed)
    H, W = (int(s) for s in rng.integers(7, 13, size=2))
    view = int(rng.choice([1, 3, 5]))
    ell = int(rng.integers(0, 4))
    R = rng.random((H, W))
    half = view // 2
    positions = [
        (int(rng.integers(half, H - half)), int(rng.integers(half, W - half)))
        for _ in range(int(rng.integers(1, 4)))
    ]
    got = select_sensor_actions(R, positions, ell=ell, gamma=G, tol=1e-11, view=view, greedy=greedy)
    assert got == slow_select(R, positions, ell=ell, gamma=G, view=view, greedy=greedy)


# -- lines 1-12 --------------------------------------------------------------------


def test_sensor_action_selector_runs_weights_reward_and_selection() -> None:
    params = Params(ell=2, sensor_view=3, v=3.33, gamma=0.9, vi_tol=1e-9)
    h = np.ones((12, 12))
    path = [(r, 9) for r in range(2, 11)]  # the Actor's path runs down column 9
    positions = [(5, 5), (9, 2)]
    R = task_driven_reward(path_weights(path, h.shape, v=3.33), h)
    for greedy in (False, True):
        got = sensor_action_selector(h, path, positions, params, greedy=greedy)
        want = select_sensor_actions(
            R, positions, ell=2, gamma=0.9, tol=1e-9, view=3, greedy=greedy
        )
        assert got == want
    # Both Sensors head east, towards the path: R~ grows far faster across the Gaussian band
    # (exp(-d^2 / 6.66)) than along the path towards the goal ((k + 1) / 9).
    assert sensor_action_selector(h, path, positions, params) == [S.RIGHT, S.RIGHT]
    # No path, no area of interest: nothing to gain, the Sensors stay.
    assert sensor_action_selector(h, [], positions, params) == [S.STAY, S.STAY]


# -- errors ----------------------------------------------------------------------------


def test_bad_input_raises_typed_errors() -> None:
    R = np.zeros((10, 10))
    kw = dict(gamma=G, tol=1e-6)
    with pytest.raises(ActionSelectorError, match=r"\(2, 5\) is not valid .* 7x7 view"):
        select_sensor_actions(R, [(2, 5)], ell=1, **kw)
    with pytest.raises(ActionSelectorError, match="ell"):
        select_sensor_actions(R, [(4, 4)], ell=-1, **kw)
    with pytest.raises(ActionSelectorError, match="ell"):
        select_sensor_actions(R, [(4, 4)], ell=1.5, **kw)
    with pytest.raises(ActionSelectorError, match="integers"):
        select_sensor_actions(R, [(4.0, 4)], ell=1, **kw)
    with pytest.raises(ActionSelectorError, match="view"):
        select_sensor_actions(R, [(4, 4)], ell=1, view=4, **kw)
    with pytest.raises(ActionSelectorError, match="finite"):
        select_sensor_actions(np.full((10, 10), np.nan), [(4, 4)], ell=1, **kw)
    with pytest.raises(ActionSelectorError, match="gamma"):
        select_sensor_actions(R, [(4, 4)], ell=1, gamma=1.0, tol=1e-6)
    with pytest.raises(ActionSelectorError, match="tol"):
        value_iteration(np.zeros(2), np.zeros((2, 1), int), gamma=G, tol=0.0)
    with pytest.raises(ActionSelectorError, match="transitions"):
        value_iteration(np.zeros(2), np.array([[0, 2], [1, 1]]), gamma=G, tol=1e-6)
    with pytest.raises(ActionSelectorError, match="transitions"):
        value_iteration(np.zeros(2), np.zeros((3, 1), int), gamma=G, tol=1e-6)
    with pytest.raises(ActionSelectorError, match=r"\(H, W\)"):
        sensor_action_selector(np.ones(100), [], [(4, 4)], Params())
    assert issubclass(ActionSelectorError, TdeError)


@pytest.mark.parametrize("greedy", [False, True])
def test_tiny_rewards_still_steer_the_sensor(greedy: bool) -> None:
    """Policy is scale-invariant: rewards of 1e-12 steer exactly like rewards of 1.

    Far from pi*_t the path weights are ~exp(-d^2 / 2v), far below vi_tol; an
    absolute tie tolerance would leave the Sensor in place (STAY) there.
    """
    R = np.zeros((21, 21))
    R[10, 14] = 1.0  # seen only from the state to the right (view cols 8..14)
    big = select_sensor_actions(R, [(10, 10)], ell=1, gamma=0.9, tol=1e-6, greedy=greedy)
    tiny = select_sensor_actions(R * 1e-12, [(10, 10)], ell=1, gamma=0.9, tol=1e-6,
                                 greedy=greedy)
    assert big == tiny == [SensorAction.RIGHT]

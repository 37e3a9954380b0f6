"""Sensors that move several cells per round (``sensor_speed``): Algorithm 1 on the lattice
``p0 + s (i, j)``, the edge rule, the Overlapping region, and the parameter checks."""

from __future__ import annotations

import numpy as np
import pytest

from common.action_selector import (
    ActionSelectorError,
    SensorAction,
    apply_sensor_move,
    build_sensor_mdp,
    neighbourhood_states,
    select_sensor_actions,
    sensor_action_selector,
    view_rewards,
)
from common.params import ConfigError, Params, load_params
from common.weights import path_weights, task_driven_reward
from tests.common.mdp_helpers import policy_iteration

S = SensorAction
G = 0.9


def cells(states: np.ndarray) -> list[tuple[int, int]]:
    return [(int(r), int(c)) for r, c in states.tolist()]


# -- parameters ---------------------------------------------------------------------


def test_defaults_are_the_papers_unit_moves_and_todays_start_radius() -> None:
    p = Params()
    assert (p.sensor_speed, p.sensor_start_radius) == (1, 16)
    assert Params(sensor_speed=4, sensor_start_radius=0).sensor_speed == 4


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("sensor_speed = 0", "'sensor_speed' must be an integer >= 1"),
        ("sensor_speed = -2", "'sensor_speed' must be an integer >= 1"),
        ("sensor_speed = 1.5", "'sensor_speed' must be an integer"),
        ("sensor_speed = true", "'sensor_speed' must be an integer"),
        ("sensor_start_radius = -1", "'sensor_start_radius' must be an integer >= 0"),
        ("sensor_start_radius = 'far'", "'sensor_start_radius' must be an integer"),
    ],
)
def test_bad_speed_and_radius_name_the_file_and_field(tmp_path, text: str, needle: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(f"[params]\n{text}\n")
    with pytest.raises(ConfigError) as e:
        load_params(f)
    assert needle in str(e.value) and str(f) in str(e.value)


@pytest.mark.parametrize("bad", [0, -1, True, 2.0])
def test_params_built_in_code_check_the_speed_too(bad) -> None:
    with pytest.raises(ConfigError, match="'sensor_speed'"):
        Params(sensor_speed=bad)
    with pytest.raises(ActionSelectorError, match="speed"):
        select_sensor_actions(np.zeros((9, 9)), [(4, 4)], ell=1, gamma=G, tol=1e-9, speed=bad)


# -- states and moves, by hand ------------------------------------------------------


def test_states_are_the_lattice_of_moves_where_the_view_fits() -> None:
    # 20 x 20 map, view 3 (valid rows/cols 1..18). Speed 2, l = 1 around (5, 5): a 3 x 3
    # lattice two cells apart.
    assert cells(neighbourhood_states((5, 5), 1, (20, 20), 3, speed=2)) == [
        (r, c) for r in (3, 5, 7) for c in (3, 5, 7)]
    # At row 2 the row above (0) is off the valid area: 2 x 3 states, not shifted or clamped.
    assert cells(neighbourhood_states((2, 5), 1, (20, 20), 3, speed=2)) == [
        (r, c) for r in (2, 4) for c in (3, 5, 7)]
    # Speed 3, l = 2 around (4, 4) on 12 x 12: rows/cols 4 + 3i for |i| <= 2 in 1..10.
    assert cells(neighbourhood_states((4, 4), 2, (12, 12), 3, speed=3)) == [
        (r, c) for r in (1, 4, 7, 10) for c in (1, 4, 7, 10)]
    # l = 0: the Sensor's own cell only, at any speed.
    assert cells(neighbourhood_states((4, 4), 0, (12, 12), 3, speed=3)) == [(4, 4)]


def test_a_move_blocked_at_the_map_or_neighbourhood_edge_keeps_the_sensor_in_place() -> None:
    rmap = view_rewards(np.zeros((20, 20)), 3)
    mdp = build_sensor_mdp(rmap, (2, 5), ell=1, view=3, claimed=np.zeros((20, 20), bool),
                           speed=2)
    states = cells(mdp.states)
    at = states.index
    assert mdp.current == at((2, 5))
    # From (2, 5): UP to row 0 would put the 3 x 3 view off the map (a one-cell UP to
    # row 1 would fit, but a move is two cells): STAY. DOWN, LEFT, RIGHT go two cells.
    assert mdp.transitions[at((2, 5))].tolist() == [
        at((2, 5)), at((2, 5)), at((4, 5)), at((2, 3)), at((2, 7))]
    # From (4, 7): DOWN (6, 7) and RIGHT (4, 9) leave the neighbourhood (valid cells).
    assert mdp.transitions[at((4, 7))].tolist() == [
        at((4, 7)), at((2, 7)), at((4, 7)), at((4, 5)), at((4, 7))]
    # The real move follows the same rule (the Actor's prediction, the Sensor's move).
    assert apply_sensor_move((2, 5), S.UP, (20, 20), 3, 2) == (2, 5)
    assert apply_sensor_move((2, 5), S.UP, (20, 20), 3, 1) == (1, 5)
    assert apply_sensor_move((2, 5), S.RIGHT, (20, 20), 3, 2) == (2, 7)
    assert apply_sensor_move((2, 17), S.RIGHT, (20, 20), 3, 2) == (2, 17)  # col 19: off
    assert apply_sensor_move((2, 5), S.STAY, (20, 20), 3, 2) == (2, 5)


def test_a_reward_between_lattice_cells_is_not_reached_but_one_on_it_is() -> None:
    # view 1, speed 2, Sensor at (4, 4) on 9 x 9: a reward at (4, 5) lies between the
    # lattice's columns 4 and 6; one at (4, 6) is on it.
    R = np.zeros((9, 9))
    R[4, 5] = 1.0
    kw = dict(ell=1, gamma=G, tol=1e-9, view=1, speed=2)
    assert select_sensor_actions(R, [(4, 4)], **kw) == [S.STAY]
    R[2, 4] = 0.5
    assert select_sensor_actions(R, [(4, 4)], **kw) == [S.UP]
    assert select_sensor_actions(R, [(4, 4)], greedy=True, **kw) == [S.UP]


# -- Overlapping with two Sensors -----------------------------------------------------


def overlap_reward() -> np.ndarray:
    # 11 x 14, view 1: R = 1 at (5, 6), R = 0.5 at (5, 10).
    R = np.zeros((11, 14))
    R[5, 6] = 1.0
    R[5, 10] = 0.5
    return R


@pytest.mark.parametrize("greedy", [False, True])
def test_overlapping_zeroes_the_states_within_an_earlier_sensors_region(greedy: bool) -> None:
    R = overlap_reward()
    kw = dict(ell=1, gamma=G, tol=1e-9, view=1, greedy=greedy, speed=2)
    # Alone at (5, 8) (lattice cols 6, 8, 10), the Sensor goes LEFT to the 1 at (5, 6).
    assert select_sensor_actions(R, [(5, 8)], **kw) == [S.LEFT]
    # After a Sensor at (5, 5): its states are cols 3, 5, 7 (none is (5, 6)), but its
    # region is cols 3..7 (Chebyshev <= l s = 2), which holds (5, 6): the second Sensor
    # goes RIGHT to the 0.5. The first sees no reward on its own lattice and stays.
    assert select_sensor_actions(R, [(5, 5), (5, 8)], **kw) == [S.STAY, S.RIGHT]
    # Listed first, the Sensor at (5, 8) is not affected.
    assert select_sensor_actions(R, [(5, 8), (5, 5)], **kw) == [S.LEFT, S.STAY]


def test_overlapping_rewards_state_by_state() -> None:
    R = overlap_reward()
    rmap = view_rewards(R, 1)
    claimed = np.zeros(R.shape, bool)
    # what select_sensor_actions claims for a first Sensor at (5, 5), l = 1, speed 2
    claimed[3:8, 3:8] = True
    second = build_sensor_mdp(rmap, (5, 8), ell=1, view=1, claimed=claimed, speed=2)
    for (r, c), rew in zip(cells(second.states), second.rewards, strict=True):
        assert rew == (0.0 if c <= 7 and 3 <= r <= 7 else rmap[r, c]), (r, c)


# -- an independent slow formulation -------------------------------------------------


def slow_select(R, positions, *, ell, view, speed, greedy, old_rule=False):
    """Algorithm 1 with loops and sets. ``old_rule``: the unit-move implementation before
    sensor_speed (states within Chebyshev l, Overlapping on the states already considered)."""
    H, W = R.shape
    half = view // 2
    claimed: set[tuple[int, int]] = set()
    earlier: list[tuple[int, int]] = []
    out = []
    for r0, c0 in positions:
        states = [(r0 + speed * i, c0 + speed * j)
                  for i in range(-ell, ell + 1) for j in range(-ell, ell + 1)]
        states = [(r, c) for r, c in states if half <= r < H - half and half <= c < W - half]
        idx = {s: k for k, s in enumerate(states)}
        overlapped = claimed if old_rule else {
            s for s in states
            if any(max(abs(s[0] - e[0]), abs(s[1] - e[1])) <= ell * speed for e in earlier)}
        rew = np.array([0.0 if s in overlapped else
                        R[s[0] - half: s[0] + half + 1, s[1] - half: s[1] + half + 1].sum()
                        for s in states])
        if rew.size and np.abs(rew).max() > 0:
            rew = rew / np.abs(rew).max()
        deltas = [(0, 0), (-speed, 0), (speed, 0), (0, -speed), (0, speed)]
        T = np.array([[idx.get((r + dr, c + dc), idx[r, c]) for dr, dc in deltas]
                      for r, c in states])
        score = rew if greedy else policy_iteration(rew, T, G)
        q = score[T[idx[r0, c0]]]
        out.append(SensorAction(int(np.flatnonzero(q >= q.max() - 1e-9)[0])))
        claimed |= set(states)
        earlier.append((r0, c0))
    return out


def random_case(seed: int, speed: int):
    rng = np.random.default_rng(seed)
    H, W = (int(s) for s in rng.integers(7, 16, size=2))
    view = int(rng.choice([1, 3, 5]))
    half = view // 2
    positions = [(int(rng.integers(half, H - half)), int(rng.integers(half, W - half)))
                 for _ in range(int(rng.integers(1, 4)))]
    return rng.random((H, W)), positions, view, int(rng.integers(0, 4))


@pytest.mark.parametrize("seed", range(12))
@pytest.mark.parametrize("greedy", [False, True])
def test_speed_1_gives_the_old_unit_move_actions(seed: int, greedy: bool) -> None:
    R, positions, view, ell = random_case(seed, 1)
    want = slow_select(R, positions, ell=ell, view=view, speed=1, greedy=greedy, old_rule=True)
    kw = dict(ell=ell, gamma=G, tol=1e-11, view=view, greedy=greedy)
    assert select_sensor_actions(R, positions, **kw) == want
    assert select_sensor_actions(R, positions, speed=1, **kw) == want


@pytest.mark.parametrize("seed", range(12))
@pytest.mark.parametrize("speed", [2, 3])
@pytest.mark.parametrize("greedy", [False, True])
def test_speed_s_matches_the_slow_formulation(seed: int, speed: int, greedy: bool) -> None:
    R, positions, view, ell = random_case(100 + seed, speed)
    want = slow_select(R, positions, ell=ell, view=view, speed=speed, greedy=greedy)
    got = select_sensor_actions(R, positions, ell=ell, gamma=G, tol=1e-11, view=view,
                                greedy=greedy, speed=speed)
    assert got == want


def test_sensor_action_selector_reads_the_speed_from_params() -> None:
    h = np.ones((15, 15))
    path = [(r, 11) for r in range(1, 14)]  # the Actor's path runs down column 11
    base = Params(ell=1, sensor_view=3, vi_tol=1e-9)
    for speed in (1, 2, 3):
        p = base.replace(sensor_speed=speed)
        R = task_driven_reward(path_weights(path, h.shape, v=p.v), h)
        want = select_sensor_actions(R, [(7, 5)], ell=1, gamma=p.gamma, tol=p.vi_tol, view=3,
                                     speed=speed)
        assert sensor_action_selector(h, path, [(7, 5)], p) == want == [S.RIGHT]

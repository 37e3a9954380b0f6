"""The Sensor Action Selector: Algorithm 1 (alg:sensor_action_selector), Eq. (reward_MDP),
Eq. (value_function).

Per Sensor, at every step, an MDP ``<L^s, U^s, R~^s, gamma, p>`` on the lattice of valid
cells ``l`` moves of ``speed`` cells around it, solved by value iteration (or, ``greedy``,
the best immediate reward). A move that leaves the neighbourhood or the valid area is a
STAY (:func:`apply_sensor_move`, the one rule every caller uses); ties within ``tol`` go
to STAY, UP, DOWN, LEFT, RIGHT in that order; an earlier Sensor's region gives later ones
zero reward (Overlapping). The rules and why: ``docs/design.md``, "Sensor action selector".
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from common.errors import TdeError
from common.grid import Cell, finite_grid, window_fits
from common.params import Params
from common.weights import path_weights, task_driven_reward


class ActionSelectorError(TdeError, ValueError):
    """Bad input to the Sensor action selector; the message names what is wrong."""


class SensorAction(IntEnum):
    """A Sensor's move; the integer value is the tie-breaking order."""

    STAY = 0
    UP = 1
    DOWN = 2
    LEFT = 3
    RIGHT = 4

    @property
    def delta(self) -> Cell:
        """``(d_row, d_col)`` of a one-cell move (UP decreases the row); a Sensor of
        speed ``s`` moves ``s`` times this (:func:`apply_sensor_move`)."""
        return _DELTAS[self]


_DELTAS: dict[int, Cell] = {0: (0, 0), 1: (-1, 0), 2: (1, 0), 3: (0, -1), 4: (0, 1)}
_DELTA_ARRAY = np.array([_DELTAS[a] for a in range(len(_DELTAS))], dtype=np.int64)


@dataclass(frozen=True, eq=False)
class SensorMdp:
    """One Sensor's MDP at one step (Algorithm 1, lines 6-8).

    ``states`` is ``(n, 2)`` cells (row-major), ``rewards`` the ``(n,)``
    rewards R~ after Overlapping, ``transitions[i, a]`` the state index reached
    from state ``i`` by ``SensorAction(a)``, and ``current`` the index of the
    Sensor's own cell.
    """

    states: np.ndarray
    rewards: np.ndarray
    transitions: np.ndarray
    current: int


def valid_sensor_position(cell: Cell, shape: tuple[int, int], view: int = 7) -> bool:
    """True when the Sensor's ``view x view`` window centred on ``cell`` lies on the map."""
    return window_fits((int(cell[0]), int(cell[1])), (view, view), shape)


def apply_sensor_move(cell: Cell, action: SensorAction | int, shape: tuple[int, int],
                      view: int, speed: int = 1) -> Cell:
    """Where a Sensor at ``cell`` is after ``action``: ``speed`` cells in its direction,
    or ``cell`` itself when the view would not fit there (the edge rule). The Actor's
    prediction, the Sensor's own move and the MDP's moves all follow this rule."""
    dr, dc = SensorAction(action).delta
    nxt = (int(cell[0]) + speed * dr, int(cell[1]) + speed * dc)
    return nxt if valid_sensor_position(nxt, shape, view) else (int(cell[0]), int(cell[1]))


def _lattice_axis(x0: int, ell: int, speed: int, lo: int, hi: int) -> np.ndarray:
    """``x0 + speed i`` for ``|i| <= ell`` that lie in ``lo..hi``, increasing."""
    i = np.arange(-ell, ell + 1, dtype=np.int64)
    x = x0 + speed * i
    return x[(x >= lo) & (x <= hi)]


def neighbourhood_states(position: Cell, ell: int, shape: tuple[int, int], view: int,
                         speed: int = 1) -> np.ndarray:
    """``States(p, l)``: the valid Sensor cells ``position + speed (i, j)``, ``|i|, |j| <= ell``.

    Returns an ``(n, 2)`` int64 array of ``(row, col)`` in row-major order; it
    contains ``position`` itself when that is valid (an invalid ``position``
    is rejected by :func:`select_sensor_actions`). With ``speed = 1``: the valid
    cells within Chebyshev distance ``ell``. Sensors fly over obstacles, so map values
    never exclude a state.
    """
    r0, c0 = int(position[0]), int(position[1])
    half = view // 2
    rows = _lattice_axis(r0, ell, speed, half, shape[0] - 1 - half)
    cols = _lattice_axis(c0, ell, speed, half, shape[1] - 1 - half)
    rr, cc = np.meshgrid(rows, cols, indexing="ij")
    return np.stack([rr.ravel(), cc.ravel()], axis=1).astype(np.int64)


def claim_region(claimed: np.ndarray, position: Cell, ell: int, speed: int = 1) -> None:
    """Mark, in ``claimed``, a Sensor's neighbourhood region for Overlapping: the cells
    within Chebyshev distance ``ell speed`` of ``position`` (clipped to the map)."""
    r0, c0, reach = int(position[0]), int(position[1]), ell * speed
    H, W = claimed.shape
    claimed[max(r0 - reach, 0): min(r0 + reach, H - 1) + 1,
            max(c0 - reach, 0): min(c0 + reach, W - 1) + 1] = True


def view_rewards(R: np.ndarray, view: int) -> np.ndarray:
    """Eq. (reward_MDP) for every centre: the sum of ``R`` over the ``view x view`` window.

    Returns an ``(H, W)`` array; centres whose window does not fit on the map
    (invalid Sensor positions) are NaN. Computed with one 2-D cumulative sum.
    Units: those of ``R``.
    """
    R = _check_reward_map(R)
    _check_view(view)
    H, W = R.shape
    out = np.full((H, W), np.nan)
    if view > H or view > W:
        return out
    S = np.zeros((H + 1, W + 1))
    S[1:, 1:] = R.cumsum(axis=0).cumsum(axis=1)
    sums = S[view:, view:] - S[:-view, view:] - S[view:, :-view] + S[:-view, :-view]
    half = view // 2
    out[half : H - half, half : W - half] = sums
    return out


def value_iteration(
    rewards: np.ndarray, transitions: np.ndarray, *, gamma: float, tol: float
) -> np.ndarray:
    """Eq. (value_function) for deterministic moves: ``V <- R~ + gamma max_a V[T[:, a]]``.

    ``rewards`` is ``(n,)``, ``transitions`` ``(n, m)`` next-state indices.
    Starts from ``V = 0`` and stops after the first update whose sup-norm is
    below ``tol``, so ``|V - V*| <= gamma tol / (1 - gamma)``. The loop is
    capped at the contraction bound ``log(tol / |R~|_inf) / log(gamma)`` plus
    a margin, so floating-point stalling cannot hang it. Returns ``(n,)``: V in the units
    of the reward (weighted uncertainty, map-value units summed over a view), discounted.
    """
    r = np.asarray(rewards, dtype=np.float64)
    T = np.asarray(transitions)
    _check_mdp(r, T, gamma, tol)
    V = np.zeros_like(r)
    if r.size == 0:
        return V
    scale = float(np.max(np.abs(r))) if r.size else 0.0
    cap = 2 + (math.ceil(math.log(tol / scale) / math.log(gamma)) if scale > tol else 0)
    moves = np.ascontiguousarray(T.T)  # (m, n): the max runs over contiguous rows, ~4x faster
    for _ in range(cap + 10):
        V_new = r + gamma * V[moves].max(axis=0)
        done = float(np.max(np.abs(V_new - V))) < tol
        V = V_new
        if done:
            break
    return V


def build_sensor_mdp(
    reward_map: np.ndarray, position: Cell, *, ell: int, view: int, claimed: np.ndarray,
    speed: int = 1,
) -> SensorMdp:
    """Algorithm 1 lines 6-8 for one Sensor: states, rewards R~ with Overlapping, moves.

    ``reward_map`` is the output of :func:`view_rewards`; ``claimed`` is an
    ``(H, W)`` bool array of the regions of earlier Sensors (:func:`claim_region`;
    states there get zero reward). A move goes ``speed`` cells. Raises
    :class:`ActionSelectorError` when ``position`` is not a valid Sensor cell.
    """
    shape = reward_map.shape
    if not valid_sensor_position(position, shape, view):
        raise ActionSelectorError(
            f"Sensor position {tuple(position)} is not valid on the {shape[0]}x{shape[1]} map: "
            f"its {view}x{view} view window does not fit"
        )
    states = neighbourhood_states(position, ell, shape, view, speed)
    rs, cs = states[:, 0], states[:, 1]
    rewards = np.where(claimed[rs, cs], 0.0, reward_map[rs, cs])
    index = np.full(shape, -1, dtype=np.int64)
    index[states[:, 0], states[:, 1]] = np.arange(len(states))
    nxt = states[:, None, :] + speed * _DELTA_ARRAY[None, :, :]
    inside = (nxt >= 0).all(axis=2) & (nxt[:, :, 0] < shape[0]) & (nxt[:, :, 1] < shape[1])
    target = np.full(inside.shape, -1, dtype=np.int64)
    target[inside] = index[nxt[inside][:, 0], nxt[inside][:, 1]]
    stay = np.broadcast_to(np.arange(len(states))[:, None], target.shape)
    transitions = np.where(target >= 0, target, stay)
    current = int(index[int(position[0]), int(position[1])])
    return SensorMdp(states=states, rewards=rewards, transitions=transitions, current=current)


def select_sensor_actions(
    R: np.ndarray,
    positions: Sequence[Cell],
    *,
    ell: int,
    gamma: float,
    tol: float,
    view: int = 7,
    greedy: bool = False,
    speed: int = 1,
) -> list[SensorAction]:
    """Algorithm 1 lines 4-12: one action per Sensor, in the order of ``positions``.

    ``R`` is the ``(H, W)`` task-driven reward R_t of Eq. (reward). A move goes
    ``speed`` cells. Overlapping: the neighbourhood regions of Sensors earlier in
    ``positions`` (cells within Chebyshev ``ell speed``) get zero reward for later
    ones (pass Sensors by increasing id). The action is ``argmax_a V(next(s0, a))`` at
    the Sensor's state ``s0``; values within ``tol`` of the best (rewards scaled first,
    :func:`_normalised`) tie, and ties go to the first action in the order STAY, UP,
    DOWN, LEFT, RIGHT. ``greedy=True`` (the paper's Greedy) scores the immediate reward
    ``R~(next(s0, a))`` instead of ``V``, with the same Overlapping, edge rule, tie order
    and tolerance.
    """
    if not (isinstance(ell, int | np.integer) and not isinstance(ell, bool) and ell >= 0):
        raise ActionSelectorError(f"neighbourhood radius ell must be an integer >= 0, got {ell!r}")
    if not (isinstance(speed, int | np.integer) and not isinstance(speed, bool) and speed >= 1):
        raise ActionSelectorError(f"Sensor speed must be an integer >= 1, got {speed!r}")
    speed = int(speed)
    reward_map = view_rewards(R, view)
    claimed = np.zeros(reward_map.shape, dtype=bool)
    actions = []
    for position in positions:
        cell = _check_cell(position)
        mdp = build_sensor_mdp(reward_map, cell, ell=int(ell), view=view, claimed=claimed,
                               speed=speed)
        mdp = _normalised(mdp)
        if greedy:
            _check_mdp(mdp.rewards, mdp.transitions, gamma, tol)
            scores = mdp.rewards[mdp.transitions[mdp.current]]
        else:
            values = value_iteration(mdp.rewards, mdp.transitions, gamma=gamma, tol=tol)
            scores = values[mdp.transitions[mdp.current]]
        actions.append(SensorAction(_first_best(scores, tol)))
        claim_region(claimed, cell, int(ell), speed)
    return actions


def _normalised(mdp: SensorMdp) -> SensorMdp:
    """The same MDP with rewards divided by their largest magnitude (when positive).

    The optimal policy is unchanged by a positive scaling of the rewards, but
    ``tol`` (value-iteration stop and tie width) becomes relative: far from
    pi*_t the weights of Eq. (path_weights) are tiny (exp(-d^2 / 2v)), and an
    absolute tolerance would call every move a tie and leave the Sensor still.
    """
    scale = float(np.max(np.abs(mdp.rewards))) if mdp.rewards.size else 0.0
    if not scale > 0 or not np.isfinite(scale):
        return mdp
    return dataclasses.replace(mdp, rewards=mdp.rewards / scale)


def sensor_action_selector(
    h: np.ndarray,
    path: Sequence[Cell],
    positions: Sequence[Cell],
    params: Params,
    *,
    greedy: bool = False,
) -> list[SensorAction]:
    """Algorithm 1 lines 1-12 given ``h_t``: weights, reward R_t, then each Sensor's action.

    ``h`` is the ``(H, W)`` uncertainty bound of Eq. (bounds) (line 1, computed
    by the caller); ``path`` the Actor's current path ``pi*_t``; ``positions``
    the Sensors' cells by increasing sensor id. Uses ``params.v``, ``ell``,
    ``gamma``, ``vi_tol``, ``sensor_view`` and ``sensor_speed``.
    """
    hh = np.asarray(h, dtype=np.float64)
    if hh.ndim != 2:
        raise ActionSelectorError(f"h must be an (H, W) array, got shape {hh.shape}")
    weights = path_weights(path, hh.shape, v=params.v)
    R = task_driven_reward(weights, hh)
    return select_sensor_actions(
        R,
        positions,
        ell=params.ell,
        gamma=params.gamma,
        tol=params.vi_tol,
        view=params.sensor_view,
        greedy=greedy,
        speed=params.sensor_speed,
    )


# -- helpers ------------------------------------------------------------------


def _first_best(scores: np.ndarray, tol: float) -> int:
    """Index of the first score within ``tol`` of the maximum (fixed tie order)."""
    return int(np.flatnonzero(scores >= scores.max() - tol)[0])


def _check_cell(cell: Cell) -> Cell:
    try:
        r, c = cell
        if isinstance(r, bool | float) or isinstance(c, bool | float):
            raise TypeError
        return int(r), int(c)
    except (TypeError, ValueError):
        raise ActionSelectorError(
            f"Sensor position must be a (row, col) pair of integers, got {cell!r}"
        ) from None


def _check_view(view: int) -> None:
    if not (isinstance(view, int) and view >= 1 and view % 2 == 1):
        raise ActionSelectorError(f"Sensor view must be an odd integer >= 1, got {view!r}")


def _check_reward_map(R: np.ndarray) -> np.ndarray:
    return finite_grid(R, "reward R", ActionSelectorError)


def _check_mdp(r: np.ndarray, T: np.ndarray, gamma: float, tol: float) -> None:
    if not (isinstance(gamma, int | float) and 0 < gamma < 1):
        raise ActionSelectorError(f"discount gamma must lie in (0, 1), got {gamma!r}")
    if not (isinstance(tol, int | float) and math.isfinite(tol) and tol > 0):
        raise ActionSelectorError(f"value-iteration tol must be finite and > 0, got {tol!r}")
    if r.ndim != 1 or not np.all(np.isfinite(r)):
        raise ActionSelectorError(f"rewards must be a finite (n,) array, got shape {r.shape}")
    n = r.size
    if T.ndim != 2 or T.shape[0] != n or T.shape[1] < 1 or T.dtype.kind not in "iu":
        raise ActionSelectorError(
            f"transitions must be an integer (n, m) array with n = {n}, got {T.shape} {T.dtype}"
        )
    if T.size and (T.min() < 0 or T.max() >= n):
        raise ActionSelectorError(f"transitions must index states 0..{n - 1}")

"""What the Planner prices: the map values that enter Eq. (cell_cost), per ``plan_on`` mode.

The paper plans on the decode alone (``plan_on = "decode"``): ``c_eps(p)`` of
Eq. (cell_cost) is taken of ``xhat*_t`` (Eq. decod_paper). The other modes use the
interval ``[lower, upper]`` of Eq. (x_bounds) (Proposition 1) that the Actor already
computes for ``h_t``: every map consistent with the data received, the true one
included, lies in it. Exactly observed cells have ``lower = upper = x``; a cell no
data touches has ``[0, 1]``. Units: map values in [0, 1].

Modes (``docs/design.md``, "Planning under compression uncertainty"):

``decode``
    The paper: the values are ``xhat``.
``interval``
    A cell is *decided* when its interval lies on one side of ``eps``
    (``upper <= eps``: traversable for sure; ``lower > eps``: an obstacle for sure);
    decided cells keep ``xhat``. An undecided cell (``lower <= eps < upper``) is priced
    as if nothing had been sent about it: the decoder's prior mean 0.5.
``interval-clip``
    As ``interval``, but an undecided cell keeps ``min(xhat, eps)``: it is never a wall
    unless the data prove it is one.
``floor``
    As ``decode``, except that an undecided cell is priced at least at the prior 0.5:
    data that do not decide a cell may warn (a mean above the prior keeps its price) but
    may not lure (a mean below it is raised to what unknown ground costs). Cells nothing
    informs, decided cells and the Actor's own observations keep the paper's prices.
``warn``
    Sensor data may warn but never lure: a cell Sensor data cover and the Actor has not
    seen is priced at least at the prior 0.5, decided or not. A window proved free costs
    what unknown ground costs, so a street the drones mapped is no cheaper than the
    unknown one beside it (on a binary map, 0.025 against 0.525 a cell: the paper's
    pricing follows a mapped street 21 times as long); a mean above the prior keeps its
    price (and above ``eps`` is a wall). The Actor's own observations keep the paper's
    prices. It gives up what a mapped cost below the prior says on a terrain map.
``proven``
    Sensor data count only where they prove an obstacle (``lower > eps``, priced at
    ``xhat``, a wall); every other cell they cover and the Actor has not seen is priced
    at the prior 0.5, as if nothing had been sent. Neither lure (a street mapped free is
    no cheaper than unknown ground) nor hidden route (a mean above ``eps`` that proves
    nothing is no wall). It gives up every Sensor value short of a proved wall.
``checked``
    ``warn`` while the Sensors' unproven walls hold up, ``proven`` once they do not. A
    *claimed wall* is a cell Sensor data cover, the Actor has not seen, with ``xhat >
    eps`` and ``lower <= eps`` (a wall by its mean, not proved). When the Actor sees a
    cell that the last plan priced as a claimed wall, the claim is *checked* (right when
    the cell's true value is ``> eps``). While ``(right + 1) / (checked + 2) >= 1/2`` (the
    share of claims that held, with one right and one wrong claim as the prior) the
    claims stand and the values are ``warn``'s; below it the claimed walls are priced at
    the prior 0.5, as if nothing had been sent (``proven``'s value there), the rest as
    ``warn``. :class:`WallClaims` keeps the count.
``majority``
    ``warn``, except that an unproven Sensor wall stands only where the data prove that
    most of a window it lies in is blocked. A cell Sensor data cover and the Actor has not
    seen, with ``xhat > eps`` and ``lower <= eps``, is a wall (priced at ``xhat``) when
    some compressed cell containing it has at most a share ``WALL_SHARE = 1/2`` of
    traversable cells by Cantelli's inequality on its mean and variance
    (:func:`common.uncertainty.free_share_bound`, ``free_share``); otherwise it is priced
    at the prior 0.5, as if nothing had been sent. Proved walls (``lower > eps``) stay
    walls; every other Sensor-informed cell is priced as ``warn`` prices it. A payload
    sent without the variance cannot be tested so: its means above ``eps`` stand (free
    share 0, ``ActorLogic.free_share``), as with ``warn``. A window that is mostly wall
    keeps its claim (a corridor under a mean of 6/7 stays hidden); a mixed window whose
    mean is just above ``eps`` hides no route.
``majority-strict``
    As ``majority``, but a payload sent without the variance is tested by the box's
    spread bound ``V_i <= m_i (1 - m_i)`` (a whole-window mean needs ``m_i >= 0.854`` for a
    majority).
``lower``
    The optimistic bound: the values are ``lower`` (the least each cell can be).
``calibrated``
    ``xhat``, except that a cell nothing informs (no Sensor data cover it, the Actor has
    not seen it) is priced at the *calibrated mean* instead of the prior 0.5: the mean of
    ``xhat`` over the cells Sensor data cover and the Actor has not seen (a drone's view
    falls on walls and streets alike, the Actor's own views mostly on free cells), capped
    at ``eps`` so unknown ground stays traversable; 0.5 while no Sensor data came.
``interval-calibrated``
    As ``interval``, with undecided cells priced at the calibrated mean.
``clip-calibrated``
    Undecided cells at ``min(xhat, eps)`` (as ``interval-clip``), cells nothing informs
    at the calibrated mean (as ``calibrated``).

Without Sensor data every mode but ``lower`` prices as the paper does: the Uninformed
Actor, and so C_max, is the paper's.
"""

from __future__ import annotations

import numpy as np

from common.params import PLAN_ON_MODES

PLAN_ON = PLAN_ON_MODES

#: The decoder's prior mean of every cell (Eq. decod_paper: E[x_j] = 1/2).
PRIOR_MEAN = 0.5

#: ``majority``: an unproven Sensor wall stands where at most this share of a compressed
#: cell containing it can be traversable (most of the window is blocked).
WALL_SHARE = 0.5

#: The modes that price with the free-share bounds (``ActorLogic.free_share``).
MAJORITY_MODES = ("majority", "majority-strict")


def plan_values(mode: str, xhat: np.ndarray, lower: np.ndarray, upper: np.ndarray, *,
                eps: float, sensed: np.ndarray | None = None,
                seen: np.ndarray | None = None,
                free_share: np.ndarray | None = None) -> np.ndarray:
    """The ``(H, W)`` values whose Eq. (cell_cost) the planner minimises (see module).
    The calibrated modes, ``warn``, ``proven`` and ``majority`` need ``sensed`` (bool:
    Sensor data cover the cell, the Actor has not seen it) and ``seen`` (bool: the Actor
    observed it exactly); the majority modes also ``free_share`` (per cell, the least bound
    :func:`common.uncertainty.free_share_bound` of a compressed cell containing it; 1
    where none does)."""
    if mode == "decode":
        return xhat
    if mode == "lower":
        return np.clip(lower, 0.0, 1.0)
    undecided = (lower <= eps) & (upper > eps)
    if mode == "interval":
        return np.where(undecided, PRIOR_MEAN, xhat)
    if mode == "interval-clip":
        return np.where(undecided, np.minimum(xhat, eps), xhat)
    if mode == "floor":
        return np.where(undecided, np.maximum(xhat, PRIOR_MEAN), xhat)
    if mode == "proven":
        if sensed is None:
            raise ValueError(f"plan_on {mode!r} needs the sensed cells")
        return np.where(sensed & (lower <= eps), PRIOR_MEAN, xhat)
    if mode in MAJORITY_MODES:
        if sensed is None or free_share is None:
            raise ValueError(f"plan_on {mode!r} needs the sensed cells and the free shares")
        wall = xhat > eps
        kept = (lower > eps) | (wall & (free_share <= WALL_SHARE))
        informed = np.where(kept, xhat, np.where(wall, PRIOR_MEAN, np.maximum(xhat, PRIOR_MEAN)))
        return np.where(sensed, informed, xhat)
    if mode in ("warn", "checked"):
        if sensed is None:
            raise ValueError(f"plan_on {mode!r} needs the sensed cells")
        return np.where(sensed, np.maximum(xhat, PRIOR_MEAN), xhat)
    if mode in ("calibrated", "interval-calibrated", "clip-calibrated"):
        if sensed is None or seen is None:
            raise ValueError(f"plan_on {mode!r} needs the sensed and seen cells")
        m = calibrated_mean(xhat, sensed, eps=eps)
        if mode == "interval-calibrated":
            return np.where(undecided, m, xhat)
        blank = ~(sensed | seen)
        base = np.where(undecided, np.minimum(xhat, eps), xhat) if mode == "clip-calibrated" \
            else xhat
        return np.where(blank, m, base)
    raise ValueError(f"unknown plan_on mode {mode!r} (one of {', '.join(PLAN_ON)})")


def calibrated_mean(xhat: np.ndarray, sensed: np.ndarray, *, eps: float) -> float:
    """Mean of ``xhat`` over the ``sensed`` cells, at most ``eps``; the prior 0.5 (or
    ``eps`` if lower) when there are none."""
    m = float(np.mean(xhat[sensed])) if np.any(sensed) else PRIOR_MEAN
    return min(m, eps)


class WallClaims:
    """The ``checked`` mode's evidence: which cells the last plan priced as unproven
    Sensor walls, and how many of those the Actor has since seen (``checked``) and found
    blocked (``right``). Map values in [0, 1]; cells are flat indices."""

    def __init__(self, n_cells: int) -> None:
        self.claimed = np.zeros(n_cells, dtype=bool)
        self.checked = 0
        self.right = 0

    @property
    def believed(self) -> bool:
        """The claims stand while ``(right + 1) / (checked + 2) >= 1/2``."""
        return 2 * (self.right + 1) >= self.checked + 2

    def check(self, cells: np.ndarray, values: np.ndarray, unseen: np.ndarray, *,
              eps: float) -> None:
        """The Actor sees ``cells`` (flat) with exact ``values``; ``unseen``: the flat mask
        of cells it had not seen before. Each first sight of a claimed wall is a check."""
        cells = np.asarray(cells, dtype=np.int64).reshape(-1)
        values = np.asarray(values, dtype=float).reshape(-1)
        first, index = np.unique(cells, return_index=True)  # a cell counts once per sight
        hit = unseen[first] & self.claimed[first]
        self.checked += int(hit.sum())
        self.right += int((values[index][hit] > eps).sum())
        self.claimed[first] = False

    def values(self, warn_values: np.ndarray, xhat: np.ndarray, lower: np.ndarray,
               sensed: np.ndarray, *, eps: float) -> np.ndarray:
        """The ``checked`` values from ``warn``'s; records this plan's claimed walls."""
        claimed = sensed & (xhat > eps) & (lower <= eps)
        self.claimed = claimed.reshape(-1).copy()
        if self.believed:
            return warn_values
        return np.where(claimed, PRIOR_MEAN, warn_values)

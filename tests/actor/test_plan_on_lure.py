"""A hand-worked map where the paper's planner is misled by a coarse mean and plan_on's
uncertainty-aware modes are not (issue: real maps at their own resolution).

The 10 x 13 map is free except a bay: a roof along row 2 (columns 3-9) and a far wall
down column 9 (rows 2-9), open only to the left. The Actor goes from (1, 0) to (1, 12):
straight along row 1 (13 cells). A Sensor sent the whole-window mean (theta = 10,
k = 1) of the 7 x 7 window centred at (6, 6): rows 3-9, columns 3-9, the inside of the
bay, whose 7 far-wall cells make o = 1/7 and V = (1/7)(6/7).

* The paper (Eq. decod_paper, min-norm) decodes all 49 cells to 1/7, priced 0.168 by
  Eq. (cell_cost) against 0.525 for the unknown row 1, so its first plan dives into the
  bay (under the roof, across the window at 0.168 a cell, out past the far wall). The
  wall is there, so it must turn back: its walk costs more than the Uninformed one.
* ``interval``: the window's interval is [0, 1] (nu = sqrt(49 V) = 2.45), undecided, so
  its cells are priced at the prior like unknown ones: straight along row 1.
* ``calibrated``: the unknown cells are priced at the informed mean (about 0.1), no
  dearer than the window: straight along row 1. ``lower`` prices everything at 0.
"""

from __future__ import annotations

import numpy as np
import pytest

from actor.node import ActorLogic
from actor.planner import path_cost
from actor.rounds import ActorNode, Exchange, run_rounds
from common.codebook import default_codebook
from common.codec import PayloadFormat
from common.constraints import Abstraction
from common.grid import GridMap
from common.params import Params
from common.world import World


def walk_alone(actor: ActorLogic, world: World) -> list:
    """The Actor's walk on what it knows (no Sensors): the rounds of
    :func:`actor.rounds.run_rounds` from its start to the goal."""
    node = ActorNode(actor, world)
    node.observe_here()
    run_rounds(node, Exchange(), record=False)
    assert actor.at_goal
    return actor.trajectory


H, W = 10, 13
START, GOAL = (1, 0), (1, 12)


def _truth() -> np.ndarray:
    x = np.zeros((H, W))
    x[2, 3:10] = 1.0  # the bay's roof, outside the window
    x[2:10, 9] = 1.0  # its far wall: 7 of the window's cells
    return x


def _window_mean() -> Abstraction:
    x = _truth()
    cells = np.array([r * W + c for r in range(3, 10) for c in range(3, 10)])
    vals = x.reshape(-1)[cells]
    o = vals.mean()
    return Abstraction(theta=10, cells=cells, group=np.zeros(49, dtype=np.int64),
                       mean=np.array([o]), variance=np.array([np.mean((vals - o) ** 2)]))


def _walk(mode: str, informed: bool) -> tuple[float, list, tuple]:
    p = Params(start=START, goal=GOAL, plan_on=mode, max_actor_steps=200)
    grid = GridMap(_truth(), source="lure")
    world = World(grid, actor_view=p.actor_view, sensor_view=p.sensor_view)
    actor = ActorLogic(params=p, codebook=default_codebook(), fmt=PayloadFormat.from_params(p),
                       map_shape=(H, W), selection=None)
    if informed:
        ab = _window_mean()
        actor.decoder.add(ab)
        actor.covered[ab.cells] = True
    node = ActorNode(actor, world)
    node.observe_here()
    run_rounds(node, Exchange())
    assert actor.at_goal
    first = node.rounds[0].path
    return path_cost(grid.values, actor.trajectory, a=p.a, eps=p.eps), actor.trajectory, first


def test_the_papers_planner_is_lured_into_the_window_and_pays_for_it():
    c_unin, _, _ = _walk("decode", informed=False)
    c_paper, traj, first = _walk("decode", informed=True)
    assert any(r >= 3 for r, _ in first)  # the first plan dives into the window
    assert c_unin == pytest.approx(13 * 0.025)  # straight along row 1, all free
    assert any(r >= 3 for r, _ in traj)  # and the Actor walked into the bay
    assert c_paper > c_unin
    assert len(traj) > 13


@pytest.mark.parametrize(
    "mode", ["floor", "interval", "interval-calibrated", "clip-calibrated", "calibrated",
             "lower", "warn", "proven", "majority"])
def test_uncertainty_aware_modes_go_straight(mode):
    cost, traj, first = _walk(mode, informed=True)
    assert first == tuple((1, col) for col in range(W))
    assert traj == [(1, col) for col in range(W)]
    assert cost == pytest.approx(13 * 0.025)


# -- a route the coarse mean hides ------------------------------------------------------
# 9 x 25, the Actor from (4, 0) to (4, 24). The window centred at (4, 12) (rows 1-7,
# columns 9-15) is all wall but its row 4, a corridor: o = 6/7 > eps, so the paper's
# min-norm decode makes the whole window a wall and the Actor walks round it by row 0 or
# 8 (two extra cells each way). Its interval is [0, 1] (nu = sqrt(49 (6/7)(1/7)) = 2.45):
# undecided, so ``interval`` prices it like unknown ground and goes straight, through the
# corridor it then sees. ``calibrated`` keeps the informed xhat and is fooled like the
# paper's; ``interval-calibrated`` is not.
HH, HW = 9, 25


def _corridor_truth() -> np.ndarray:
    x = np.zeros((HH, HW))
    x[1:8, 9:16] = 1.0
    x[4, 9:16] = 0.0
    return x


def _corridor_walk(mode: str, informed: bool) -> list:
    x = _corridor_truth()
    p = Params(start=(4, 0), goal=(4, 24), plan_on=mode, max_actor_steps=200)
    grid = GridMap(x, source="corridor")
    world = World(grid, actor_view=p.actor_view, sensor_view=p.sensor_view)
    actor = ActorLogic(params=p, codebook=default_codebook(), fmt=PayloadFormat.from_params(p),
                       map_shape=(HH, HW), selection=None)
    if informed:
        cells = np.array([r * HW + c for r in range(1, 8) for c in range(9, 16)])
        vals = x.reshape(-1)[cells]
        actor.decoder.add(Abstraction(theta=10, cells=cells, group=np.zeros(49, dtype=np.int64),
                                      mean=np.array([vals.mean()]),
                                      variance=np.array([vals.var()])))
        actor.covered[cells] = True
    return walk_alone(actor, world)


@pytest.mark.parametrize("mode", ["decode", "calibrated", "floor", "warn"])
def test_a_coarse_wall_hides_the_corridor_from_xhat_planners(mode):
    assert len(_corridor_walk(mode, informed=False)) == 25  # straight, Uninformed
    traj = _corridor_walk(mode, informed=True)
    assert all(c != (4, 12) for c in traj)  # never through the corridor
    assert len(traj) > 25


@pytest.mark.parametrize("mode", ["interval", "interval-calibrated", "clip-calibrated", "lower",
                                  "proven"])
def test_interval_modes_find_the_corridor(mode):
    assert _corridor_walk(mode, informed=True) == [(4, c) for c in range(HW)]


# -- a mapped street that is a detour ---------------------------------------------------
# 11 x 21, free but a wall along row 2 (columns 1-19); the Actor from (0, 0) to (0, 20),
# 21 cells along row 0. The Sensors sent three windows at full resolution (every cell
# exact, proved free): rows 4-10, columns 0-6, 7-13 and 14-20. Eq. (cell_cost) prices
# them 0.025 a cell against 0.525 for unknown ground, so a planner that prices proved-free
# data at xhat (the paper's, ``floor``, ``interval``, ``interval-clip``) goes down column 0
# (the Actor sees rows 0-2 there), along row 4 and up column 20:
# 0.075 + 0.525 + 21 x 0.025 + 4 x 0.525 = 3.225 against 3 x 0.025 + 18 x 0.525 = 9.525
# straight. It walks along row 3 (seen free
# from row 3 itself) to column 17. There the walls of row 2 are in view, and going on
# means 4 unknown cells round column 20 ((3, 20), (2, 20), (1, 20), (0, 20)) while the
# seen row 1 needs 2: 2 x 0.5 = 1 is the price of 40 seen cells, so it walks back along
# row 3 and up to row 1 (34 cells) and along row 1: 61 cells, not 21. ``warn`` prices
# the mapped cells as unknown ground, and goes straight; so does ``proven``. The
# calibrated modes and ``lower`` price unknown ground as cheap as the mapped cells (the
# calibrated mean of all-free data is 0; ``lower`` is 0 everywhere) and go straight too.
DH, DW = 11, 21


def _detour_walk(mode: str, informed: bool) -> list:
    x = np.zeros((DH, DW))
    x[2, 1:DW - 1] = 1.0
    p = Params(start=(0, 0), goal=(0, DW - 1), plan_on=mode, max_actor_steps=200)
    world = World(GridMap(x, source="detour"), actor_view=p.actor_view,
                  sensor_view=p.sensor_view)
    actor = ActorLogic(params=p, codebook=default_codebook(), fmt=PayloadFormat.from_params(p),
                       map_shape=(DH, DW), selection=None)
    if informed:
        for c0 in (0, 7, 14):
            cells = np.array([r * DW + c for r in range(4, 11) for c in range(c0, c0 + 7)])
            actor.decoder.add(Abstraction(theta=1, cells=cells, group=np.arange(49),
                                          mean=np.zeros(49), variance=np.zeros(49)))
            actor.covered[cells] = True
    return walk_alone(actor, world)


@pytest.mark.parametrize("mode", ["decode", "floor", "interval", "interval-clip"])
def test_a_mapped_detour_lures_planners_that_price_it_at_xhat(mode):
    assert _detour_walk(mode, informed=False) == [(0, c) for c in range(DW)]
    traj = _detour_walk(mode, informed=True)
    assert traj[:4] == [(r, 0) for r in range(4)]  # down column 0, towards the data
    turn = traj.index((3, 17))
    assert traj[turn + 1] == (3, 16)  # and back
    assert len(traj) == 61


@pytest.mark.parametrize("mode", ["warn", "proven", "majority", "calibrated",
                                  "interval-calibrated", "clip-calibrated", "lower"])
def test_modes_that_price_unknown_ground_no_dearer_are_not_lured(mode):
    assert _detour_walk(mode, informed=True) == [(0, c) for c in range(DW)]


# -- checked: claims the Actor can check ------------------------------------------------
# ``checked`` believes the Sensors' unproven walls while (right + 1) / (checked + 2) >= 1/2
# of those the Actor has seen itself held. In the corridor map above 48 of the window's 49
# cells are walls: every claim the Actor checks on its way round holds, so it keeps them
# and walks round, as ``warn`` does.
def test_checked_keeps_claims_that_hold():
    assert _corridor_walk("checked", informed=True) == _corridor_walk("warn", informed=True)


# The same window, but only its far part is wall: columns 12-15 of rows 1-7 but the row-4
# corridor, and (1, 11): 25 of 49 cells, o = 25/49 = 0.510 > eps, a wall by its mean and
# not proved (interval [0, 1]). ``warn`` (and the paper's planner) walks round the whole
# window by row 0: 33 cells. Both first walk along row 4; at (4, 7) the Actor's 5 x 5 view
# takes in column 9, rows 2-6: five claimed walls, all free. (0 + 1) / (5 + 2) < 1/2:
# ``checked`` prices the window as unknown ground from then on and goes straight, through
# the corridor.
def _gate_walk(mode: str) -> list:
    x = np.zeros((HH, HW))
    x[1:8, 12:16] = 1.0
    x[4, 12:16] = 0.0
    x[1, 11] = 1.0
    p = Params(start=(4, 0), goal=(4, 24), plan_on=mode, max_actor_steps=200)
    world = World(GridMap(x, source="gate"), actor_view=p.actor_view, sensor_view=p.sensor_view)
    actor = ActorLogic(params=p, codebook=default_codebook(), fmt=PayloadFormat.from_params(p),
                       map_shape=(HH, HW), selection=None)
    cells = np.array([r * HW + c for r in range(1, 8) for c in range(9, 16)])
    vals = x.reshape(-1)[cells]
    actor.decoder.add(Abstraction(theta=10, cells=cells, group=np.zeros(49, dtype=np.int64),
                                  mean=np.array([vals.mean()]), variance=np.array([vals.var()])))
    actor.covered[cells] = True
    traj = walk_alone(actor, world)
    return traj, actor.wall_claims


def test_checked_drops_claims_the_actor_finds_wrong():
    warn, _ = _gate_walk("warn")
    checked, claims = _gate_walk("checked")
    assert (4, 12) not in warn and len(warn) > 25  # round the window
    assert checked == [(4, c) for c in range(HW)]  # straight, through the corridor
    assert claims.checked >= 5


# -- majority: claims most of whose window the data prove blocked -------------------------
# ``majority`` keeps an unproven wall where Cantelli's inequality on the window's mean and
# variance bounds its traversable share by 1/2. The corridor window (42 walls in 49):
# o = 6/7, V = (6/7)(1/7) = 0.122, k = o - eps = 0.356: q = V / (V + k^2) = 0.491 <= 1/2,
# so the claim stands and it walks round as ``warn`` does (the corridor stays hidden: the
# price of keeping walls that are mostly walls). The gate window (25 walls in 49):
# o = 0.510, k = 0.009, q = 0.9997: no majority, priced as unknown ground, and it goes
# straight through, as ``proven`` does.
def test_majority_keeps_a_window_that_is_mostly_wall():
    from common.uncertainty import free_share_bound
    x = _corridor_truth()
    cells = np.array([r * HW + c for r in range(1, 8) for c in range(9, 16)])
    vals = x.reshape(-1)[cells]
    ab = Abstraction(theta=10, cells=cells, group=np.zeros(49, dtype=np.int64),
                     mean=np.array([vals.mean()]), variance=np.array([vals.var()]))
    q = free_share_bound(ab, Params().eps)[1][0]
    assert q == pytest.approx((6 / 49) / (6 / 49 + (6 / 7 - 0.501) ** 2)) and q <= 0.5
    assert _corridor_walk("majority", informed=True) == _corridor_walk("warn", informed=True)


def test_majority_drops_a_mixed_window_just_above_eps():
    warn, _ = _gate_walk("warn")
    majority, _ = _gate_walk("majority")
    assert (4, 12) not in warn and len(warn) > 25
    assert majority == [(4, c) for c in range(HW)]

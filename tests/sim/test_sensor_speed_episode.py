"""Sensors of speed s > 1 in whole episodes: the Actor's prediction of every Sensor's cell is
where the Sensor goes, routes keep their square, starts honour sensor_start_radius."""

from __future__ import annotations

import numpy as np
import pytest

from actor.rounds import run_rounds
from common.codebook import default_codebook
from common.grid import GridMap, window_fits
from common.methods import SENSOR_START_RADIUS, draw_sensor_starts, method, square_route
from common.params import Params
from common.world import BodyError, SimulatedSensorBody, World, episode_starts
from sim.episode import InProcessExchange, episode_setup, run_episode

PARAMS = Params(start=(2, 4), goal=(17, 4), T=10)


def steps_of(cells) -> np.ndarray:
    """``(n - 1, 2)`` absolute row and column change of each move."""
    return np.abs(np.diff(np.asarray(cells), axis=0))


# -- predefined square ------------------------------------------------------------------


@pytest.mark.parametrize("speed", [2, 3])
@pytest.mark.parametrize("direction", ["cw", "ccw"])
def test_square_route_keeps_the_square_and_covers_speed_cells_per_round(speed, direction):
    unit = square_route((10, 10), 60 * speed, (64, 64), 7, direction)
    r = square_route((10, 10), 60, (64, 64), 7, direction, speed=speed)
    assert len(r) == 61 and r == unit[::speed]
    assert set(r) <= set(unit[:61])  # the same 15-move square: no new cell
    assert set(steps_of(r).sum(axis=1).tolist()) == {speed}  # speed cells of path per round


def test_square_route_at_speed_3_by_hand() -> None:
    # side 15: corners after 15, 30, 45 cells = rounds 5, 10, 15; a lap is 20 rounds
    r = square_route((10, 10), 20, (64, 64), 7, "cw", speed=3)
    assert (r[1], r[5], r[10], r[15], r[20]) == ((10, 13), (10, 25), (25, 25), (25, 10),
                                                (10, 10))
    # speed 2: round 8 is 16 cells on, one past the corner (10, 25): an L-shaped move
    r2 = square_route((10, 10), 8, (64, 64), 7, "cw", speed=2)
    assert (r2[7], r2[8]) == ((10, 24), (11, 25))


def test_a_shifted_square_is_reached_speed_cells_per_round() -> None:
    r = square_route((60, 60), 60, (64, 64), 7, "cw", speed=2)
    assert r[0] == (60, 60) and r[15] == (45, 45)  # lead-in of 30 cells: 15 rounds
    assert all(window_fits(c, (7, 7), (64, 64)) for c in r)
    assert set(steps_of(r).sum(axis=1).tolist()) == {2}
    with pytest.raises(ValueError, match="speed"):
        square_route((10, 10), 5, (64, 64), 7, "cw", speed=0)


# -- starts -------------------------------------------------------------------------


def test_episode_starts_use_the_start_radius() -> None:
    grid = GridMap(np.zeros((64, 64)))
    p = Params()
    assert p.sensor_start_radius == SENSOR_START_RADIUS
    same = draw_sensor_starts(np.random.default_rng([0, 3]), 3, (64, 64), 7, p.start)
    assert episode_starts(0, 3, 3, grid, p) == same  # the default draws as before
    for radius in (0, 2, 40):
        starts = episode_starts(0, 3, 1, grid, p.replace(sensor_start_radius=radius))
        assert all(max(abs(r - 6), abs(c - 29)) <= radius for r, c in starts)


# -- whole episodes -------------------------------------------------------------------


class CheckingPredictions(InProcessExchange):
    """The in-memory round, asserting after the payloads are in that the Actor's position of
    each Sensor for the next round is where the Sensor's body went (with central selection;
    otherwise the Actor moves it by STAY: the payload header's cell). Rounds t <= T only."""

    def __init__(self, es, m) -> None:
        super().__init__(es)
        self.m = m

    def stopped(self, t: int) -> bool:
        return t > self.setup.params.T

    def exchange(self, node, plan, active) -> None:
        actor = node.logic
        predicted = dict(actor.sensor_positions)  # from u^s_t, before any payload
        sensed = {n.logic.sensor_id: n.body.position() for n in self.setup.nodes}
        super().exchange(node, plan, active)
        for n in self.setup.nodes:
            sid, now = n.logic.sensor_id, n.body.position()
            if self.m.selection is not None:  # the Actor chose the move: it knows where it leads
                assert actor.sensor_positions[sid] == predicted[sid] == now, plan.t
            else:  # the Sensor chose (own, predefined): the Actor knows the header's cell
                assert actor.sensor_positions[sid] == sensed[sid], plan.t


def run_checking_predictions(grid: GridMap, params: Params, name: str, starts):
    """sim.episode.run_episode's rounds (actor.rounds.run_rounds) with the predictions checked."""
    m = method(name)
    es = episode_setup(grid, params, m, starts, default_codebook())
    es.node.observe_here()
    run_rounds(es.node, CheckingPredictions(es, m), record=False)
    assert all(n.rejected == 0 for n in es.nodes)
    return {n.logic.sensor_id: n.body.trajectory for n in es.nodes}


@pytest.mark.parametrize(("name", "speed", "ell"), [
    ("tde", 2, 1), ("tde", 3, 2), ("greedy", 2, 1), ("tde", 1, 1)])
def test_the_actor_predicts_where_each_sensor_goes(wall, name, speed, ell) -> None:
    p = PARAMS.replace(sensor_speed=speed, ell=ell, T=12)
    trajectories = run_checking_predictions(wall, p, name, [(6, 6), (13, 8)])
    moves = np.concatenate([steps_of(tr) for tr in trajectories.values()])
    # every move is a STAY or speed cells along one axis, and some Sensor did move
    assert all(tuple(d) in {(0, 0), (speed, 0), (0, speed)} for d in moves.tolist())
    assert moves.sum() > 0


@pytest.mark.parametrize("speed", [2, 3])
def test_a_single_sensor_selecting_its_own_moves_goes_speed_cells(wall, speed) -> None:
    p = PARAMS.replace(sensor_speed=speed, T=12)
    tr = run_checking_predictions(wall, p, "tde-single", [(6, 6)])[1]
    assert all(tuple(d) in {(0, 0), (speed, 0), (0, speed)} for d in steps_of(tr).tolist())
    assert steps_of(tr).sum() > 0
    res = run_episode(wall, p, method("tde-single"), [(6, 6)])
    assert res.rejected == 0 and res.sensor_trajectories[1] == tr[: len(res.sensor_trajectories[1])]


@pytest.mark.parametrize("name", ["as", "fi"])
def test_a_predefined_route_sensor_follows_its_route_at_speed_2(wall, name) -> None:
    p = PARAMS.replace(sensor_speed=2, T=12)
    res = run_episode(wall, p, method(name), [(5, 5)])
    sent = min(p.T + 1, res.steps)
    route = square_route((5, 5), p.T, wall.shape, 7, "cw", speed=2)
    assert res.sensor_trajectories[1][:sent] == route[:sent]
    assert res.rejected == 0


def test_a_body_refuses_a_move_beyond_its_speed(wall) -> None:
    body = SimulatedSensorBody(World(wall, actor_view=5, sensor_view=7, sensor_speed=2), (6, 6))
    body.move_to((6, 8))
    body.move_to((7, 9))  # an L of two cells (a route's corner)
    with pytest.raises(BodyError, match="sensor_speed = 2"):
        body.move_to((10, 9))
    assert body.trajectory == [(6, 6), (6, 8), (7, 9)]

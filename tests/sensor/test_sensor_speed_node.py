"""A Sensor of speed s > 1: its own moves, a predefined route after lost rounds, the
vehicle body's timeout per cell, and the runtime loop against the in-process episode."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from common.action_selector import SensorAction
from common.codebook import default_codebook
from common.codec import PayloadFormat
from common.grid import GridMap
from common.messages import PlanMessage
from common.methods import method
from common.mission import Mission
from common.params import Params
from common.transport.bus import InMemoryHub
from common.world import SimulatedSensorBody, World
from sensor.node import SensorLogic, SensorNode
from sensor.vehicle_body import VehicleBody
from sim.episode import run_episode
from tests.runtime.test_equivalence import run_in_process


def _node(speed: int, policy: str = "central", route=()):
    p = Params(start=(2, 2), goal=(12, 12), T=20, sensor_speed=speed)
    grid = GridMap(np.random.default_rng(0).uniform(0, 1, (16, 16)))
    logic = SensorLogic(sensor_id=1, params=p, codebook=default_codebook(),
                        fmt=PayloadFormat.from_params(p), map_shape=grid.shape, policy=policy,
                        route=route)
    world = World(grid, actor_view=5, sensor_view=7, sensor_speed=speed)
    body = SimulatedSensorBody(world, (5, 5))
    return SensorNode(logic, InMemoryHub().bus("s1"), body), body


def plan(t: int, action: SensorAction | None = None) -> bytes:
    actions = {} if action is None else {1: int(action)}
    return PlanMessage(t=t, path=((2, 2),), actions=actions).encode()


def test_central_actions_move_speed_cells_and_stop_at_the_edge() -> None:
    # 16 x 16, view 7: valid rows/cols 3..12. Speed 3 from (5, 5).
    node, body = _node(3)
    for t, a in enumerate([SensorAction.RIGHT, SensorAction.RIGHT, SensorAction.RIGHT,
                           SensorAction.UP, SensorAction.DOWN, SensorAction.STAY]):
        node.handle(plan(t, a))
    # RIGHT to 8, to 11, then 14 would put the view off the map: STAY; UP to row 2: off,
    # STAY; DOWN to row 8; STAY.
    assert body.trajectory == [(5, 5), (5, 8), (5, 11), (5, 11), (5, 11), (8, 11), (8, 11)]
    assert node.rejected == 0


def test_a_predefined_route_sensor_rejoins_its_route_speed_cells_per_round() -> None:
    """After lost plans the route's next cell is far: speed cells towards it, rows first
    (an L when the row needs fewer), never a jump, which the body refuses."""
    route = [(5, 5), (5, 7), (5, 9), (7, 9), (9, 9), (9, 7), (9, 5)]  # a speed-2 route
    node, body = _node(2, "predefined", route)
    node.handle(plan(0))
    node.handle(plan(4))  # rounds 1-3 lost: (9, 7) is 4 + 0 cells away from (5, 7)
    node.handle(plan(5))  # towards (9, 5): from (7, 7) two rows
    node.handle(plan(6))  # past the route's end: its last cell, (9, 5), from (9, 7)
    assert body.trajectory == [(5, 5), (5, 7), (7, 7), (9, 7), (9, 5)]
    node2, body2 = _node(3, "predefined", [(5, 5), (5, 8), (6, 10), (9, 10)])
    node2.handle(plan(0))
    node2.handle(plan(2))  # (9, 10) is 4 + 2 cells from (5, 8): three rows first
    assert body2.trajectory == [(5, 5), (5, 8), (8, 8)]
    node2.handle(plan(3))  # (9, 10) is 1 + 2 = 3 cells from (8, 8): there
    assert body2.trajectory[-1] == (9, 10)
    node3, body3 = _node(3, "predefined", [(5, 5), (5, 5), (7, 12)])
    node3.handle(plan(1))  # (7, 12) from (5, 5): two rows, then one column (an L)
    assert body3.trajectory == [(5, 5), (7, 6)]
    assert node.rejected == node2.rejected == node3.rejected == 0


class FakeLink:
    sysid = 1

    def __init__(self, start) -> None:
        self.cell = start
        self.timeouts: list[float] = []

    def position_cell(self):
        return self.cell

    def goto_cell(self, cell, timeout: float):
        self.timeouts.append(timeout)
        self.cell = cell
        return SimpleNamespace(reached=True)


def test_the_vehicle_body_allows_move_timeout_per_cell_of_the_move() -> None:
    world = World(GridMap(np.zeros((16, 16))), actor_view=5, sensor_view=7, sensor_speed=3)
    link = FakeLink((5, 5))
    body = VehicleBody(link, world, move_timeout_s=30.0)
    for target in [(5, 8), (5, 8), (5, 9), (7, 10)]:
        body.position()  # SensorNode reads the position before every move
        body.move_to(target)
    # 3 cells, a STAY (as one cell), 1 cell, an L of 2 + 1 cells
    assert link.timeouts == [90.0, 30.0, 30.0, 90.0]
    assert body.moves == 4 and body.missed == 0




@pytest.mark.parametrize(("name", "sensors"), [("tde", 2), ("tde-single", 1), ("as", 1)])
def test_the_runtime_at_speed_2_equals_the_in_process_episode(name: str, sensors: int) -> None:
    mission = Mission(method=name, seed=5, map_size=(32, 32)).override(
        sensors=sensors, sets=("T=6", "start=[3, 14]", "goal=[22, 25]", "sensor_speed=2"))
    mission.check()
    run, reports = run_in_process(mission)
    starts = mission.sensor_starts()
    ref = run_episode(mission.grid, mission.params,
                      method(mission.method, direction=mission.direction),
                      [starts[s] for s in mission.sensor_ids])
    for key in ("actor_path", "cost", "bits_total", "bits_per_sensor", "rejected"):
        assert run.summary[key] == ref.summary()[key], key
    for sid, rep in reports.items():
        cells = [tuple(r.position) for r in rep.rounds]
        assert cells == ref.sensor_trajectories[sid][: len(cells)]
        moves = np.abs(np.diff(np.asarray(cells), axis=0)).sum(axis=1)
        assert set(moves.tolist()) <= {0, 2} and moves.sum() > 0, moves
        assert rep.rejected_plans == 0

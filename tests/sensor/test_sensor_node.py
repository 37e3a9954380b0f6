"""SensorNode: one payload per round; a repeated plan gets the same payload, never a new one."""

from __future__ import annotations

import numpy as np

from common.codebook import default_codebook
from common.codec import PayloadFormat
from common.grid import GridMap
from common.messages import PlanMessage
from common.params import Params
from common.transport.bus import InMemoryHub
from common.world import SimulatedSensorBody, World
from sensor.node import SensorLogic, SensorNode


def test_repeated_plan_gets_the_same_payload_and_stale_ones_nothing() -> None:
    p = Params(start=(2, 2), goal=(12, 12), T=5)
    grid = GridMap(np.random.default_rng(0).uniform(0, 1, (16, 16)))
    hub = InMemoryHub()
    uplink = hub.bus("actor").subscribe("s/*")
    logic = SensorLogic(sensor_id=1, params=p, codebook=default_codebook(),
                        fmt=PayloadFormat.from_params(p), map_shape=grid.shape)
    body = SimulatedSensorBody(World(grid, actor_view=5, sensor_view=7), (5, 5))
    node = SensorNode(logic, hub.bus("s1"), body)
    plan = PlanMessage(t=0, path=((2, 2), (2, 3)), actions={1: 4}).encode()
    assert node.handle(plan) is not None
    assert node.handle(plan) is None  # the Actor restarted and sent round 0 again
    node.handle(PlanMessage(t=1, path=((2, 3),), actions={}).encode())
    assert node.handle(plan) is None  # round 0 is stale now
    got = [m.payload for m in uplink.drain()]
    assert len(got) == 3 and got[0] == got[1] != got[2]
    assert len(node.steps) == 2 and node.resent == 1 and node.stale == 1
    assert body.trajectory == [(5, 5), (5, 6), (5, 6)]


def _node(policy: str = "central", route=(), body_cls=SimulatedSensorBody):
    p = Params(start=(2, 2), goal=(12, 12), T=20)
    grid = GridMap(np.random.default_rng(0).uniform(0, 1, (16, 16)))
    logic = SensorLogic(sensor_id=1, params=p, codebook=default_codebook(),
                        fmt=PayloadFormat.from_params(p), map_shape=grid.shape, policy=policy,
                        route=route)
    body = body_cls(World(grid, actor_view=5, sensor_view=7), (5, 5))
    return SensorNode(logic, InMemoryHub().bus("s1"), body), body


def test_a_plan_path_longer_than_the_map_is_rejected() -> None:
    """A shortest path visits a cell at most once; a longer one (up to the 1 MiB message
    cap) would stall the Sensor's path weights for seconds."""
    node, _ = _node()
    path = tuple((r % 16, c % 16) for r in range(17) for c in range(16))  # 272 > 256 cells
    assert node.handle(PlanMessage(t=0, path=path, actions={}).encode()) is None
    assert node.rejected == 1 and node.steps == []


def test_a_plan_past_the_horizon_is_rejected_and_later_plans_still_run() -> None:
    """Sensors act at t = 0..T; a plan of a later round (T = 20 here, the u16 round field
    allows 65535) must not become the Sensor's last round, which would drop every real
    plan after it as stale."""
    node, _ = _node()
    assert node.handle(PlanMessage(t=65535, path=((2, 2),), actions={}).encode()) is None
    assert node.rejected == 1 and node.steps == []
    assert node.handle(PlanMessage(t=20, path=((2, 2),), actions={}).encode()) is not None
    assert node.handle(PlanMessage(t=21, path=((2, 2),), actions={}).encode()) is None
    assert node.rejected == 2 and len(node.steps) == 1 and node.stale == 0


def test_a_predefined_route_sensor_rejoins_its_route_after_skipped_rounds() -> None:
    """A lost plan makes the route's next cell non-adjacent: one move towards it (row first),
    never a jump, which the body refuses."""
    route = [(5, 5), (5, 6), (5, 7), (5, 8), (6, 8), (7, 8), (8, 8)]
    node, body = _node("predefined", route)
    node.handle(PlanMessage(t=0, path=((2, 2),), actions={}).encode())
    node.handle(PlanMessage(t=4, path=((2, 2),), actions={}).encode())  # rounds 1-3 lost
    node.handle(PlanMessage(t=5, path=((2, 2),), actions={}).encode())
    assert body.trajectory == [(5, 5), (5, 6), (6, 6), (7, 6)]  # towards (7, 8), then (8, 8)
    assert node.rejected == 0


class _StuckBody(SimulatedSensorBody):
    def move_to(self, target) -> None:
        from common.world import BodyError

        raise BodyError(f"motor failure on the way to {target}")


def test_a_body_that_cannot_move_is_counted_and_the_sensor_goes_on() -> None:
    node, body = _node(body_cls=_StuckBody)
    assert node.handle(PlanMessage(t=0, path=((2, 2),), actions={1: 4}).encode()) is not None
    assert node.handle(PlanMessage(t=1, path=((2, 2),), actions={1: 4}).encode()) is not None
    assert node.rejected == 2 and len(node.steps) == 2
    assert body.trajectory == [(5, 5)]

"""SensorNode: one payload per round; a repeated plan gets the same payload, never a new one."""

from __future__ import annotations

import numpy as np

from common.bus import InMemoryHub
from common.codebook import default_codebook
from common.codec import PayloadFormat
from common.grid import GridMap
from common.messages import PlanMessage
from common.params import Params
from sensor.node import SensorLogic, SensorNode
from sim.world import SimulatedSensorBody, World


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
    assert len(node.steps) == 2 and node.resent == 1
    assert body.trajectory == [(5, 5), (5, 6), (5, 6)]

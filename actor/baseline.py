"""The Uninformed baseline: the Actor alone on the map, planning on its own views only.

:func:`uninformed_cost` is the cost C of ``method("uninformed")`` that the simulator's
:func:`sim.episode.run_episode` gives (the same node logic, world and round loop, without
Sensors, so without a bus); the Actor's runtime reports it as ``uninformed_cost``.
"""

from __future__ import annotations

from actor.node import ActorLogic
from actor.planner import path_cost
from common.codebook import default_codebook
from common.codec import PayloadFormat
from common.grid import GridMap
from common.methods import method
from common.params import Params
from common.world import World


def uninformed_cost(grid: GridMap, params: Params) -> float:
    """C of the Uninformed method on ``grid``: observe, plan, move one cell, until the goal
    or ``max_actor_steps``; the sum of c_eps over the cells occupied, on the true map."""
    m = method("uninformed")
    params = params.replace(transmit_variance=m.transmit_variance)
    world = World(grid, actor_view=params.actor_view, sensor_view=params.sensor_view,
                  sensor_speed=params.sensor_speed)
    actor = ActorLogic(
        params=params, codebook=default_codebook(), fmt=PayloadFormat.from_params(params),
        map_shape=grid.shape, selection=m.selection, sensor_starts={},
    )
    actor.observe(*world.actor_observation(params.start))
    t = 0
    while not actor.at_goal and t < params.max_actor_steps:
        actor.plan(t, [])
        actor.observe(*world.actor_observation(actor.advance()))
        t += 1
    return path_cost(grid.values, actor.trajectory, a=params.a, eps=params.eps)

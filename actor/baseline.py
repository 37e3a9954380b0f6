"""The Uninformed baseline: the Actor alone on the map, planning on its own views only.

:func:`uninformed_cost` is the cost C of ``method("uninformed")``: the rounds of
:func:`actor.rounds.run_rounds` without Sensors (so without a bus), exactly what the
simulator's :func:`sim.episode.run_episode` gives; the Actor's runtime reports it as
``uninformed_cost``.
"""

from __future__ import annotations

from actor.rounds import ActorNode, Exchange, run_rounds
from common.grid import GridMap
from common.methods import method
from common.params import Params


def uninformed_cost(grid: GridMap, params: Params) -> float:
    """C of the Uninformed method on ``grid``: observe, plan, move one cell, until the goal
    or ``max_actor_steps``; the sum of c_eps over the cells occupied, on the true map."""
    m = method("uninformed")
    node = ActorNode.build(grid, params, m, {})
    node.observe_here()
    steps = run_rounds(node, Exchange(), record=False)
    return node.result(m.name, steps, record=False).cost

"""The Actor's own Uninformed baseline (actor/baseline.py) is the simulator's Uninformed run."""

from __future__ import annotations

import pytest

from actor.baseline import uninformed_cost
from common.maps import default_map
from common.methods import method
from common.params import Params
from sim.episode import run_episode


@pytest.mark.parametrize("size, params", [
    (64, Params()),
    (32, Params(start=(3, 14), goal=(22, 25))),
    (32, Params(start=(3, 14), goal=(22, 25), plan_on="decode", max_actor_steps=12)),
])
def test_uninformed_cost_is_run_episodes(size, params) -> None:
    grid = default_map(size)
    assert uninformed_cost(grid, params) == run_episode(grid, params, method("uninformed")).cost

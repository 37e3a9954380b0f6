"""One in-process episode: bookkeeping checked against independent recomputation."""

from __future__ import annotations

import numpy as np
import pytest

from actor.planner import cell_cost
from common.codebook import default_codebook
from common.codec import PayloadFormat
from common.grid import window_fits
from common.methods import method, square_route
from common.params import Params
from sim.episode import run_episode

PARAMS = Params(start=(2, 4), goal=(17, 4), T=10)


def unit_moves(cells) -> bool:
    d = np.abs(np.diff(np.asarray(cells), axis=0)).sum(axis=1)
    return bool(np.all(d <= 1))


def test_uninformed_goes_round_the_wall(wall) -> None:
    res = run_episode(wall, PARAMS, method("uninformed"))
    assert res.reached_goal and res.actor_path[0] == (2, 4) and res.actor_path[-1] == (17, 4)
    assert unit_moves(res.actor_path)
    assert all(wall.values[c] <= PARAMS.eps for c in res.actor_path)
    assert res.bits_total == 0 and res.sensor_trajectories == {}
    # the only way down is through columns 15..19 of row 10
    assert any(r == 10 and c >= 15 for r, c in res.actor_path)
    # cost = sum of c_eps over the occupied cells on the true map, start included
    c = cell_cost(wall.values, a=PARAMS.a, eps=PARAMS.eps)
    assert res.cost == pytest.approx(sum(c[p] for p in res.actor_path))
    assert res.steps == len(res.actor_path) - 1


def test_task_driven_episode_bookkeeping(wall) -> None:
    starts = [(6, 6), (13, 8)]
    res = run_episode(wall, PARAMS, method("tde"), starts, record=True)
    assert res.reached_goal
    cb = default_codebook()
    fmt = PayloadFormat.from_params(PARAMS)
    sent = min(PARAMS.T + 1, res.steps)
    for sid, thetas in res.thetas.items():
        assert len(thetas) == sent
        # bits from the codec's formula n_a + k n_m for every payload sent
        assert res.bits_per_sensor[sid] == sum(4 + cb.template(t).k * 24 for t in thetas)
        assert res.bits_per_sensor[sid] == sum(fmt.body_bits(cb.template(t).k) for t in thetas)
        traj = res.sensor_trajectories[sid]
        assert len(traj) == sent  # one cell per payload: what the runtime's Actor sees too
        assert traj[0] == starts[sid - 1] and unit_moves(traj)
        assert all(window_fits(c, (7, 7), wall.shape) for c in traj)
    assert res.rejected == 0
    assert res.uplink_bytes == sum(
        8 + (fmt.body_bits(cb.template(t).k) + 7) // 8 for ts in res.thetas.values() for t in ts)
    assert [r.t for r in res.rounds] == list(range(res.steps))
    assert res.estimate is not None and res.estimate.shape == wall.shape


def test_same_seed_same_episode(wall) -> None:
    starts = [(6, 6), (13, 8)]
    a = run_episode(wall, PARAMS, method("tde"), starts)
    b = run_episode(wall, PARAMS, method("tde"), starts)
    assert a.summary() == b.summary() and a.thetas == b.thetas


@pytest.mark.parametrize("name", ["tde", "greedy", "tde-single"])
def test_the_pruned_encoder_gives_the_exhaustive_episode(wall, name: str) -> None:
    """encoder_prune (default) against every candidate decoded: the same episode."""
    starts = [(6, 6), (13, 8)] if name != "tde-single" else [(6, 6)]
    ell = PARAMS.replace(ell=2)
    a = run_episode(wall, ell, method(name), starts)
    b = run_episode(wall, ell.replace(encoder_prune=False), method(name), starts)
    assert a.summary() == b.summary() and a.thetas == b.thetas


def test_fi_sends_every_cell_at_full_resolution_means_only(wall) -> None:
    res = run_episode(wall, PARAMS, method("fi"), [(5, 5)])
    sent = min(PARAMS.T + 1, res.steps)
    assert res.thetas[1] == [1] * sent
    assert res.bits_total == sent * (4 + 49 * 12)
    route = square_route((5, 5), PARAMS.T, wall.shape, 7, "cw")
    assert res.sensor_trajectories[1][: sent] == route[: sent]


def test_single_sensor_sends_no_variance(wall) -> None:
    res = run_episode(wall, PARAMS, method("tde-single"), [(6, 6)])
    cb = default_codebook()
    assert res.bits_total == sum(4 + cb.template(t).k * 12 for t in res.thetas[1])


def test_step_cap_is_a_reported_failure(wall) -> None:
    res = run_episode(wall, PARAMS.replace(max_actor_steps=5), method("uninformed"))
    assert not res.reached_goal and res.steps == 5

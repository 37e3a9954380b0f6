"""``tde bench episode --profile``: the parts it reports are the ones the episode runs."""

from __future__ import annotations

from bench.episode import PARTS, profile_shares
from common.maps import default_map
from common.params import Params
from common.world import episode_starts
from sim.experiments import SCENARIOS, Variant


def test_profile_shares_are_disjoint_parts_of_the_episode_with_clarabel_inside_the_decodes():
    grid, params = default_map(), Params().replace(T=4)
    s1 = SCENARIOS["scenario1"]
    l10 = next(v for v in s1.variants if v.label == "l = 10")
    shares = profile_shares(grid, params, l10, episode_starts(0, 0, s1.n_sensors, grid, params))
    assert set(shares) == {label for label, _, _ in PARTS}
    assert all(0.0 <= v <= 1.0 for v in shares.values())
    # every part was found (a renamed function would give 0 and the report would lie)
    assert all(v > 0.0 for v in shares.values()), shares
    outer = shares["encoder"] + shares["actor_decode"] + shares["planner"] + shares[
        "action_selection"]
    assert outer <= 1.0 + 1e-9
    assert shares["clarabel"] <= shares["encoder"] + shares["actor_decode"] + 1e-9


def test_timed_episode_reports_the_time_inside_clarabel_within_its_wall_time():
    from bench.episode import timed_episode

    grid, params = default_map(), Params().replace(T=4)
    s1 = SCENARIOS["scenario1"]
    l10 = next(v for v in s1.variants if v.label == "l = 10")
    starts = episode_starts(0, 0, s1.n_sensors, grid, params)
    dt, summary, clarabel_s = timed_episode(grid, params, l10, "", starts)
    assert summary["bits_total"] > 0  # Sensors sent quantised payloads: the Actor solved
    assert 0.0 < clarabel_s < dt
    dt_u, _, clarabel_u = timed_episode(grid, params, Variant("Uninformed", "uninformed"), "", [])
    assert clarabel_u == 0.0 < dt_u  # exact observations only: no solver call


def test_tolerance_sweep_solves_the_same_problems_at_each_tolerance():
    from bench.episode import TOLERANCES, tolerance_sweep

    grid, params = default_map(), Params().replace(T=3)
    s1 = SCENARIOS["scenario1"]
    greedy = next(v for v in s1.variants if v.label == "Greedy")
    sweep = tolerance_sweep(grid, params, greedy, episode_starts(0, 0, s1.n_sensors, grid, params))
    assert list(sweep) == [label for label, _ in TOLERANCES]
    counts = {r["problems"] for r in sweep.values()}
    assert len(counts) == 1 and counts.pop() > 0
    assert all(r["clarabel_s"] > 0 and r["iterations"] > 0 for r in sweep.values())
    # a looser tolerance never needs more interior-point iterations on the same problems
    its = [r["iterations"] for r in sweep.values()]
    assert its[0] >= its[1] >= its[2], its

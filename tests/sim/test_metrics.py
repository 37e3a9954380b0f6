"""Eq. (time_ratio) and Eq. (bit_ratio) on hand-worked numbers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from sim.metrics import bit_ratios, bits_reference, cost_ratios, mean_ci95


def test_cost_ratio_by_hand() -> None:
    # C_max = 200; costs 60, 100, 140 -> ratios 0.3, 0.5, 0.7, r_cost = 0.5
    r = cost_ratios([60, 100, 140], 200.0)
    assert r.tolist() == pytest.approx([0.3, 0.5, 0.7])
    mean, half = mean_ci95(r)
    # s = 0.2, t_{0.975, 2} = 4.302652..., half = 4.3027 * 0.2 / sqrt(3)
    assert mean == pytest.approx(0.5)
    assert half == pytest.approx(4.302652729911275 * 0.2 / np.sqrt(3))
    with pytest.raises(ValueError):
        cost_ratios([1.0], 0.0)


def test_bit_ratio_uses_the_method_with_most_total_bits() -> None:
    bits = {"a": [100, 300], "b": [200, 100], "c": [50, 50]}
    # totals 400, 300, 100 -> B_max is method a, episode by episode
    assert bits_reference(bits) == "a"
    r = bit_ratios(bits)
    assert r["a"].tolist() == [1.0, 1.0]
    assert r["b"].tolist() == pytest.approx([2.0, 1 / 3])
    assert r["c"].tolist() == pytest.approx([0.5, 1 / 6])


def test_bit_ratio_against_a_reference_that_sent_nothing_is_undefined_not_zero() -> None:
    bits = {"a": [0, 100], "b": [5, 0], "c": [0, 7]}
    # totals 100, 5, 7 -> B_max is a; in episode 0 it sent nothing
    r = bit_ratios(bits)
    assert r["a"].tolist() == [0.0, 1.0]  # 0 / 0: nothing sent by either
    assert np.isnan(r["b"][0]) and r["b"][1] == 0.0  # 5 / 0 is undefined
    assert r["c"].tolist() == [0.0, pytest.approx(0.07)]
    assert np.isnan(mean_ci95(r["b"])[0])


def test_a_tie_on_total_bits_goes_to_the_last_name_whatever_the_order() -> None:
    assert bits_reference({"a": [10, 0], "b": [0, 10]}) == "b"
    assert bits_reference({"b": [0, 10], "a": [10, 0]}) == "b"


def test_ci_matches_scipy_interval() -> None:
    x = np.random.default_rng(4).normal(size=40)
    mean, half = mean_ci95(x)
    lo, hi = stats.t.interval(0.95, len(x) - 1, loc=x.mean(), scale=stats.sem(x))
    assert (mean - half, mean + half) == pytest.approx((lo, hi))
    assert mean_ci95([2.0]) == (2.0, 0.0)


def test_r_cost_floor_is_the_best_true_map_path_over_c_max() -> None:
    """3 x 3 map, start (0, 0), goal (0, 2), a = 0.025: straight across costs
    (0 + a) + (0.4 + a) + (0 + a) = 0.475; around the blocked centre, 7 free cells,
    7 a = 0.175. So C_opt = 0.175 and, with C_max = 0.35, the floor is 0.5."""
    from common.grid import GridMap
    from common.params import Params
    from sim.experiments import SCENARIOS, full_knowledge_cost, markdown_table, summarise

    grid = GridMap(np.array([[0.0, 0.4, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]]))
    params = Params().replace(start=(0, 0), goal=(0, 2))
    c_opt = full_knowledge_cost(grid, params)
    assert c_opt == pytest.approx(7 * 0.025)
    s2 = SCENARIOS["scenario2"]
    rows = [{"method": v.label, "cost": 0.3, "bits": 10.0, "reached_goal": True,
             "path_length": 7.0, "steps": 6.0, "bits_per_sensor": 10.0} for v in s2.variants]
    summary = summarise(rows, s2, 0.35, c_opt=c_opt)
    assert summary["c_opt"] == pytest.approx(0.175)
    assert summary["r_cost_floor"] == pytest.approx(0.5)
    assert "r_cost floor (C_opt / C_max, the best path on the true map): 0.50" in markdown_table(
        summary)
    # a walled goal: the best path crosses the wall at Eq. (cell_cost)'s price N (eps + a),
    # as the Actor's own C would: a + 3 (0.501 + 0.025) + a = 1.628
    walled = GridMap(np.array([[0.0, 1.0, 0.0]]))
    assert full_knowledge_cost(walled, params) == pytest.approx(0.05 + 3 * 0.526)


def test_a_one_episode_table_says_it_has_no_interval() -> None:
    from sim.experiments import markdown_table

    row = {"r_cost": 0.5, "r_cost_ci95": 0.0, "r_bits": 1.0, "r_bits_ci95": 0.0,
           "success_rate": 1.0}
    one = markdown_table({"sims": 1, "methods": {"A": row}})
    assert "0.50 (one episode: no interval)" in one and "±" not in one
    assert "0.50 ± 0.00" in markdown_table({"sims": 2, "methods": {"A": row}})


def test_one_direction_rows_keep_their_counts_as_integers_two_directions_average() -> None:
    """episodes.csv: steps, path length and bits of one run stay integers; AS and FI rows
    are the mean of the clockwise and counter-clockwise runs (floats, possibly x.5)."""
    from sim.experiments import SCENARIOS, merge_directions

    s2 = SCENARIOS["scenario2"]

    def run(label: str, direction: str, steps: int, bits: int) -> dict:
        return {"method": label, "direction": direction, "sim": 0, "reached_goal": True,
                "cost": 1.0 + steps, "steps": steps, "path_length": steps + 1, "bits": bits,
                "bits_per_sensor": float(bits), "starts": "20,13"}

    raw = []
    for v in s2.variants:
        if v.directions == ("",):
            raw.append(run(v.label, "", 305, 3112))
        else:
            raw += [run(v.label, "cw", 300, 1000), run(v.label, "ccw", 301, 1001)]
    rows = {r["method"]: r for r in merge_directions(raw, s2, 1)}
    one = rows["Task-Driven Exploration"]
    assert (one["steps"], one["path_length"], one["bits"]) == (305, 306, 3112)
    assert all(type(one[k]) is int for k in ("steps", "path_length", "bits"))
    two = rows["Predefined path AS"]
    assert two["direction"] == "ccw+cw"
    assert (two["steps"], two["path_length"], two["bits"], two["cost"]) == (300.5, 301.5,
                                                                            1000.5, 301.5)

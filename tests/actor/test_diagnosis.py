"""actor.diagnosis: per-round counts of where the plan was misled, on hand-worked maps."""

from __future__ import annotations

import numpy as np

from actor.diagnosis import diagnose_round, episode_diagnosis, templates_sent

A, EPS = 0.025, 0.501


def test_hand_worked_round_counts_each_kind_once():
    # 3 x 4 truth: a wall at (0, 2); the best true route from (0, 0) to (0, 3) goes
    # down and around: (0,0) (1,0)? no: (0,0) (0,1) (1,1) (1,2) (1,3) (0,3)
    truth = np.zeros((3, 4))
    truth[0, 2] = 1.0
    # the planner priced the wall traversable (from Sensor data) and (1, 2) blocked
    values = np.full((3, 4), 0.5)
    values[0, 2] = 0.2
    values[1, 2] = 0.9
    covered = np.zeros((3, 4), dtype=bool)
    covered[0, 1:3] = True
    path = ((0, 0), (0, 1), (0, 2), (0, 3))  # straight through the wall
    rd, bad, hid = diagnose_round(4, path, values, truth, covered, (0, 3), a=A, eps=EPS)
    assert rd.t == 4 and rd.path_cells == 3  # the Actor's own cell is not counted
    assert rd.false_free_sensor == 1 and rd.false_free_prior == 0
    assert rd.false_blocked == 0
    assert rd.sensor_cells == 2  # (0, 1) and (0, 2)
    # the best true route is 6 cells; the plan is 4: two shorter than any real route
    assert rd.excess == 4 - 6
    assert rd.hidden == 1 and hid.tolist() == [1 * 4 + 2]
    assert bad.tolist() == [0 * 4 + 2]


def test_prior_priced_obstacle_is_not_blamed_on_sensors():
    truth = np.zeros((1, 3))
    truth[0, 1] = 1.0
    values = np.full((1, 3), 0.5)  # nothing sent: the prior
    covered = np.zeros((1, 3), dtype=bool)
    rd, bad, _ = diagnose_round(0, ((0, 0), (0, 1), (0, 2)), values, truth, covered, (0, 2),
                                a=A, eps=EPS)
    assert (rd.false_free_sensor, rd.false_free_prior) == (0, 1)
    assert bad.size == 0


def test_templates_sent_and_sentence():
    tpl = templates_sent({1: [10, 10, 1]}, {1: [(3, 3), (3, 4), (4, 4)]})
    assert tpl["1"]["counts"] == {"1": 1, "10": 2}
    assert tpl["1"]["sent"] == [[0, 3, 3, 10], [1, 3, 4, 10], [2, 4, 4, 1]]
    truth = np.zeros((1, 3))
    truth[0, 1] = 1.0
    values = np.array([[0.5, 0.1, 0.5]])
    covered = np.array([[False, True, False]])
    rd, _, _ = diagnose_round(0, ((0, 0), (0, 1), (0, 2)), values, truth, covered, (0, 2),
                              a=A, eps=EPS)
    d = episode_diagnosis([rd], tpl, cost=2.0, steps=8, uninformed=(1.0, 4),
                          codebook_k={10: 1, 1: 49})
    assert d["misled_rounds"] == 1 and d["first_misled_round"] == 0
    assert d["totals"]["false_free_sensor"] == 1
    s = d["sentence"]
    assert s.startswith("cost 2.00 x Uninformed (8 steps against 4)")
    assert "template 10, k = 1 in 2 of 3 messages" in s


def test_episode_diagnosis_from_a_simulated_episode():
    """Every round is diagnosed, and the counts agree with the per-round definition."""
    from common.maps import default_map
    from common.methods import method
    from common.params import Params
    from sim.episode import run_episode

    grid = default_map()
    p = Params(T=3, max_actor_steps=12)
    res = run_episode(grid, p, method("tde"), [(10, 27), (8, 31), (12, 33)], diagnose=True)
    assert [r.t for r in res.diagnosis] == list(range(res.steps))
    assert all(r.path_cells >= r.sensor_cells >= r.false_free_sensor for r in res.diagnosis)
    assert res.misled_cells is not None and res.hidden_cells is not None
    d = res.diagnosis_summary((1.0, 1))
    assert sum(d["rounds"]["false_free_sensor"]) == d["totals"]["false_free_sensor"]
    assert sum(int(v) for v in d["templates"]["1"]["counts"].values()) == len(res.thetas[1])

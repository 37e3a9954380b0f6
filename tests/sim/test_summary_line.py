"""The one summary line ``tde sim``, ``tde actor``, ``tde launch`` and ``tde demo`` print:
the cost against Uninformed (``cost_ratio``) and the bits (``bits_total``, ``r_bits``)."""

from __future__ import annotations

import json

from actor.cli import episode_line, summary_line
from deploy.main import main

EPISODE = {"method": "tde", "reached_goal": True, "cost": 92.9444, "steps": 287,
           "bits_total": 10212, "uninformed_cost": 113.4631, "cost_ratio": 0.819154}


def test_the_line_gives_the_cost_ratio_and_the_bits() -> None:
    assert episode_line(EPISODE) == ("tde: reached_goal=True cost=92.944 (uninformed 113.463, "
                                     "cost_ratio=0.819) steps=287 bits_total=10212")
    assert episode_line({**EPISODE, "r_bits": 0.25}).endswith("bits_total=10212 r_bits=0.250")


def test_without_a_baseline_the_line_has_no_ratio() -> None:
    s = {**EPISODE, "uninformed_cost": None, "cost_ratio": None}
    assert episode_line(s) == "tde: reached_goal=True cost=92.944 steps=287 bits_total=10212"
    zero = episode_line({**EPISODE, "uninformed_cost": 0.0, "cost_ratio": None})
    assert "(uninformed 0.000, cost_ratio=n/a)" in zero


def test_the_runtime_line_adds_the_verdicts() -> None:
    s = {**EPISODE, "runtime": {"rounds_communicated": 61},
         "verdicts": {"accepted": 183, "stale": 0, "malformed": 0}}
    assert summary_line(s) == (episode_line(EPISODE)
                               + " | rounds=61 accepted=183 stale=0 malformed=0")


def test_tde_sim_prints_the_line_and_keeps_the_json(capsys, tmp_path) -> None:
    argv = ["sim", "--method", "tde", "--l", "2", "--sensors", "1", "--seed", "1",
            "--set", "T=3"]
    assert main(argv) == 0
    line = capsys.readouterr().out.splitlines()[0]
    assert main([*argv, "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert line == episode_line(s)
    assert f"cost_ratio={s['cost_ratio']:.3f}" in line and f"bits_total={s['bits_total']}" in line

"""``tde sim`` and ``tde experiment`` as a user runs them."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from common.cli import main

BOSTON_START, BOSTON_GOAL = "4,6", "28,30"


def tde(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "common.cli", *args], capture_output=True,
                          text=True, timeout=timeout)


def test_sim_json_has_the_documented_keys(tmp_path, boston_path) -> None:
    out = tde("sim", "--method", "tde", "--l", "2", "--sensors", "2", "--seed", "3",
              "--map", str(boston_path), "--map-size", "32", "--start", BOSTON_START,
              "--goal", BOSTON_GOAL, "--set", "T=6", "--snapshot", "2,5",
              "--out", str(tmp_path), "--json")
    assert out.returncode == 0, out.stderr
    s = json.loads(out.stdout)
    for key in ("reached_goal", "cost", "uninformed_cost", "bits_total", "bits_per_sensor",
                "actor_path", "steps"):
        assert key in s
    assert s["actor_path"][0] == [4, 6] and sum(s["bits_per_sensor"].values()) == s["bits_total"]
    assert (tmp_path / "snapshot_t2.png").stat().st_size > 1000
    assert (tmp_path / "decoded.png").exists() and (tmp_path / "summary.json").exists()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--start", "500,3"], "off"),
        (["--goal=-1,3"], "goal"),
        (["--map", "/nonexistent/x.map"], "x.map"),
        (["--set", "gamma=2"], "gamma"),
        (["--set", "nonsense"], "KEY=VALUE"),
    ],
)
def test_bad_input_fails_before_any_work(capsys, args, needle) -> None:
    assert main(["sim", *args]) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


def test_blocked_goal_is_refused(capsys, boston_path) -> None:
    import numpy as np

    from common.maps import load_map

    g = load_map(boston_path, size=(32, 32))
    r, c = map(int, np.argwhere(g.values > 0.9)[0])
    assert main(["sim", "--map", str(boston_path), "--map-size", "32", "--start",
                 BOSTON_START, "--goal", f"{r},{c}"]) == 2
    assert "goal" in capsys.readouterr().err


def test_experiment_outputs_and_worker_independence(tmp_path, boston_path) -> None:
    common = ["experiment", "scenario2", "--sims", "2", "--seed", "5", "--map",
              str(boston_path), "--map-size", "32", "--start", BOSTON_START, "--goal",
              BOSTON_GOAL, "--set", "T=6", "--json"]
    one = tde(*common, "--workers", "1", "--out", str(tmp_path / "w1"))
    two = tde(*common, "--workers", "2", "--out", str(tmp_path / "w2"))
    assert one.returncode == 0 and two.returncode == 0, one.stderr + two.stderr
    s1, s2 = json.loads(one.stdout), json.loads(two.stdout)
    assert s1["methods"] == s2["methods"]
    for m in s1["methods"].values():
        assert {"r_cost", "r_cost_ci95", "r_bits", "success_rate"} <= set(m)
    assert s1["methods"]["Predefined path FI"]["r_bits"] == pytest.approx(1.0)
    csv1 = (tmp_path / "w1" / "episodes.csv").read_text()
    assert csv1 == (tmp_path / "w2" / "episodes.csv").read_text()
    assert len(csv1.strip().splitlines()) == 1 + 3 * 2
    assert "r_cost" in (tmp_path / "w1" / "table.md").read_text()
    assert (tmp_path / "w1" / "ratios.png").exists()

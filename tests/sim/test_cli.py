"""``tde sim`` and ``tde experiment`` as a user runs them."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from deploy.main import main
from tests.runtime.launch_helpers import sigint_default

BOSTON_START, BOSTON_GOAL = "4,6", "28,30"


def tde(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "deploy.main", *args], capture_output=True,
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
    # the diagnosis: per round, and the templates each Sensor sent, where
    d = s["diagnosis"]
    assert d["rounds"]["t"] == list(range(s["steps"]))
    assert sorted(d["templates"]) == ["1", "2"]
    for tpl in d["templates"].values():
        assert len(tpl["sent"]) == 7 and sum(tpl["counts"].values()) == 7  # T + 1
        assert [m[0] for m in tpl["sent"]] == list(range(7))
    assert d["sentence"].startswith("cost ") and s["plan_on"] == "majority"
    assert (tmp_path / "diagnosis.png").stat().st_size > 1000
    assert json.loads((tmp_path / "summary.json").read_text())["diagnosis"] == d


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
    cfg = json.loads((tmp_path / "w1" / "config.json").read_text())
    assert cfg["command"][:3] == ["tde", "experiment", "scenario2"] and "--set" in cfg["command"]
    assert (cfg["seed"], cfg["sims"], cfg["params"]["T"], cfg["map_shape"]) == (5, 2, 6, [32, 32])
    assert cfg["params"]["start"] == [4, 6]
    assert (tmp_path / "w1" / "ratios.png").exists()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--seed", "-1"], "--seed"),
        (["--snapshot=-1", "--out", "OUT"], "--snapshot"),
        (["--snapshot", "3"], "--out"),
        (["--set", "n_a=2"], "n_a = 2"),
        (["--set", "sensor_view=5"], "sensor_view = 5"),
        (["--method", "fi", "--sensors", "3"], "one Sensor"),
        (["--sensors", "2", "--sensor-starts", "10,10;12,12;14,14"], "--sensor-starts"),
        (["--method", "uninformed", "--sensors", "2"], "no Sensors"),
        (["--map-size", "5000"], "cells a map may have"),
    ],
)
def test_bad_flags_fail_before_any_work(capsys, tmp_path, args, needle) -> None:
    args = [str(tmp_path / "o") if a == "OUT" else a for a in args]
    try:
        code = main(["sim", *args])
    except SystemExit as e:  # argparse's own refusals
        code = e.code
    assert code == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err
    assert not (tmp_path / "o" / "summary.json").exists()


def test_an_unusable_out_folder_fails_before_the_episodes(capsys, tmp_path) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    for cmd in (["sim"], ["experiment", "scenario2", "--sims", "1", "--workers", "1"]):
        assert main([*cmd, "--out", str(blocker / "sub")]) == 2
        assert "--out" in capsys.readouterr().err
    assert main(["experiment", "scenario2", "--sims", "1", "--out", str(blocker)]) == 2
    assert f"--out {blocker}: cannot create the folder" in capsys.readouterr().err


def test_a_map_too_small_for_the_sensors_is_refused(capsys, tmp_path) -> None:
    import numpy as np

    np.save(tmp_path / "free.npy", np.zeros((16, 16)))
    small = ["--map", str(tmp_path / "free.npy"), "--map-size", "7", "--start", "0,0",
             "--goal", "6,6"]
    assert main(["sim", *small]) == 2
    assert "3 Sensors need 3 distinct cells" in capsys.readouterr().err
    assert main(["sim", *small, "--method", "uninformed", "--json"]) == 0  # no Sensors: fine
    assert json.loads(capsys.readouterr().out)["reached_goal"] is True


def test_a_zero_uninformed_cost_is_refused_before_the_episodes(capsys, tmp_path) -> None:
    import numpy as np

    np.save(tmp_path / "free.npy", np.zeros((16, 16)))
    assert main(["experiment", "scenario2", "--map", str(tmp_path / "free.npy"), "--start",
                 "1,1", "--goal", "14,14", "--set", "a=0", "--sims", "1", "--workers", "1",
                 "--out", str(tmp_path / "o")]) == 2
    assert "C_max" in capsys.readouterr().err
    assert not (tmp_path / "o" / "episodes.csv").exists()


def test_start_equal_to_goal_writes_its_one_snapshot(tmp_path) -> None:
    assert main(["sim", "--start", "6,29", "--goal", "6,29", "--out", str(tmp_path)]) == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["steps"] == 0 and s["actor_path"] == [[6, 29]]
    assert sorted(p.name for p in tmp_path.glob("snapshot_*.png")) == ["snapshot_t0.png"]


def test_ctrl_c_keeps_the_finished_runs_and_leaves_no_worker_behind(tmp_path, boston_path):
    import os
    import signal
    import time

    out = tmp_path / "o"
    proc = subprocess.Popen(
        [sys.executable, "-m", "deploy.main", "experiment", "scenario2", "--sims", "40",
         "--workers", "2", "--map", str(boston_path), "--map-size", "32", "--start",
         BOSTON_START, "--goal", BOSTON_GOAL, "--set", "T=6", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        preexec_fn=sigint_default)
    partial = out / "runs.partial.csv"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (
            partial.exists() and len(partial.read_text().splitlines()) >= 3):
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGINT)  # a terminal's Ctrl-C reaches the whole group
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    kept = int(err.split("interrupted: the ")[1].split()[0])
    lines = partial.read_text().splitlines()
    assert kept >= 2 and len(lines) == 1 + kept and lines[0].startswith("method,direction,sim")
    assert not (out / "episodes.csv").exists()
    gone = time.monotonic() + 10  # the group empties once init has reaped the workers
    while time.monotonic() < gone:
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.2)
    else:
        pytest.fail("a worker of the interrupted experiment is still running")


def test_map_unknown_makes_a_ros_maps_unmapped_area_a_wall(capsys, tmp_path) -> None:
    from pathlib import Path

    yaml = Path(__file__).resolve().parents[2] / "docs" / "maps" / "turtlebot3_world"
    # the paper's start and goal lie in the TurtleBot map's unmapped (unknown) area
    args = ["sim", "--map", str(yaml / "map.yaml"), "--map-size", "64", "--method", "uninformed"]
    assert main(args) == 0
    capsys.readouterr()
    assert main([*args, "--map-unknown", "1"]) == 2
    assert "start (6, 29) is blocked" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*args, "--map-unknown", "nan"])

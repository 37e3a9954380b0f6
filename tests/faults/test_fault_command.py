"""Every fault kind through the user command: ``tde launch --fault ...`` and ``[[fault]]``.

Each test runs ``tde launch`` as a subprocess on the default 64 x 64 map with several
faults in one mission, and checks what ``summary["faults"]`` says against what was
injected, with the Actor's payload log (``--out``/actor.plog: every payload it accepted)
and each Sensor's own report as the independent record. Markers system, zenoh (about a
minute in all). The netns variants: test_fault_command_netns.py.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from actor.payload_log import logged_rounds, read_log
from common.methods import method
from common.mission import load_mission
from sim.episode import run_episode
from tests.runtime.launch_helpers import ROOT

pytestmark = [pytest.mark.system, pytest.mark.zenoh, pytest.mark.slow]

SAME = ("actor_path", "cost", "steps", "bits_total", "bits_per_sensor", "uplink_bytes",
        "reached_goal")


def launch(tmp_path: Path, *args: str, timeout: float = 150) -> tuple[int, dict, str]:
    """``tde launch ... --json --out tmp_path/out``: exit status, summary, stdout+stderr."""
    out = subprocess.run([sys.executable, "-m", "deploy.main", "launch", *args, "--json",
                          "--out", str(tmp_path / "out"), "--timeout", "140"], cwd=ROOT,
                         capture_output=True, text=True, timeout=timeout,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    lines = out.stdout.strip().splitlines()
    assert lines, out.stderr[-3000:]
    return out.returncode, json.loads(lines[-1]), out.stderr


def accepted(tmp_path: Path) -> dict[int, set[int]]:
    """Sensor -> rounds whose payload the Actor accepted (its payload log)."""
    got: dict[int, set[int]] = {}
    for r in logged_rounds(read_log(tmp_path / "out" / "actor.plog")):
        for key, _ in r.payloads:
            got.setdefault(int(key.split("/")[1]), set()).add(r.t)
    return got


def sensor_rounds(tmp_path: Path, sid: int) -> list[dict]:
    return json.loads((tmp_path / "out" / "sensors" / f"sensor{sid}.json").read_text())["rounds"]


def by_kind(s: dict) -> dict[str, dict]:
    return {f["kind"]: f for f in s["faults"]}


def write(tmp_path: Path, text: str) -> str:
    path = tmp_path / "mission.toml"
    path.write_text(text)
    return str(path)


@pytest.mark.timeout(180)
def test_kill_restart_freeze_and_drop_from_the_command_line(tmp_path) -> None:
    config = write(tmp_path, "[mission]\nsensors = 3\nround_deadline_s = 1.0\n"
                             "[params]\nT = 40\n[network]\nlease_ms = 1000\n")
    status, s, err = launch(tmp_path, "--config", config,
                            "--fault", "kill:sensor=1,round=4,restart_after_s=1.5",
                            "--fault", "freeze:sensor=2,round=4,duration_s=2",
                            "--fault", "drop:sensor=3,round=8,percent=100,until_round=10")
    assert status == 0, err[-3000:]
    f = by_kind(s)
    assert [x["index"] for x in s["faults"]] == [1, 2, 3]
    assert {x["given_in"] for x in s["faults"]} == {"--fault"}
    for x in s["faults"]:  # the launcher's clock is the Actor's: its events come after
        assert x["injected_at"] is not None and x["injected_at"] > 0
    kill, freeze, drop = f["kill"], f["freeze"], f["drop"]
    # kill: SIGKILL is seen through the token in milliseconds; restarted, taken back
    assert 0 < kill["detected_after_ms"] < 1000, kill
    assert kill["restarted_at"] - kill["injected_at"] >= 1.5
    assert kill["rejoined_round"] > 4 and kill["payloads_lost"] == 0
    # freeze: dropped when its 1 s lease ran out, back after SIGCONT
    assert 500 < freeze["detected_after_ms"] < 3000, freeze
    assert freeze["ended_at"] - freeze["injected_at"] >= 2.0
    assert freeze["rejoined_round"] > 4
    # drop 100 % in rounds 8-10: exactly those payloads of Sensor 3 are missing
    sent3 = {r["t"] for r in sensor_rounds(tmp_path, 3)}
    got = accepted(tmp_path)
    assert sent3 >= set(range(0, 41)) and got[3] == sent3 - {8, 9, 10}
    assert drop["payloads_lost"] == 3 and drop["mechanism"] == "link model"
    assert drop["link_model"] == {"offered": 3, "dropped": 3, "dropped_by": {"loss": 3}}
    assert drop["detected_after_ms"] is None and drop["rejoined_round"] is None
    # every Sensor finished; the restarted one's payloads were all accepted
    assert s["exit_status"] == {"actor": 0, "sensor1": 0, "sensor2": 0, "sensor3": 0}
    assert {r["t"] for r in sensor_rounds(tmp_path, 1)} <= got[1]
    assert s["reached_goal"]


@pytest.mark.timeout(180)
def test_partition_rate_and_a_kill_without_restart_from_the_mission_file(tmp_path) -> None:
    config = write(tmp_path, """
[mission]
sensors = 3
round_deadline_s = 1.0
[params]
T = 30
[[fault]]
kind = "partition"
sensor = 2
round = 4
duration_s = 2.0
[[fault]]
kind = "rate"
sensor = 1
round = 6
bits_per_round = 100
[[fault]]
kind = "kill"
sensor = 3
round = 3
""")
    status, s, err = launch(tmp_path, "--config", config)
    # a Sensor killed on purpose is expected: not a failure of the launch
    assert status == 0, err[-3000:]
    assert s["exit_status"]["sensor3"] == -9 and s["sensors"]["3"]["killed_by_fault"]
    assert "Sensor 3 exited" not in err
    f = by_kind(s)
    assert {x["given_in"] for x in s["faults"]} == {config}
    part, rate, kill = f["partition"], f["rate"], f["kill"]
    # partition: the relay black-holes the link, the lease runs out, then the heal
    assert part["mechanism"] == "relay black hole"
    assert 500 < part["detected_after_ms"] < 3000, part
    assert part["rejoined_round"] > 4 and part["payloads_lost"] in (0, 1)
    # rate: from round 6 a payload over 100 bits cannot pass; worked from Sensor 1's own
    # report (8 x its payload bytes per round)
    rounds1 = sensor_rounds(tmp_path, 1)
    big = {r["t"] for r in rounds1 if r["t"] >= 6 and 8 * r["payload_bytes"] > 100}
    after = [r for r in rounds1 if r["t"] >= 6]
    assert rate["link_model"]["offered"] == len(after)
    assert rate["link_model"]["dropped"] == len(big) == rate["payloads_lost"]
    assert accepted(tmp_path)[1] == {r["t"] for r in rounds1} - big
    # no model drop before round 6 (the link was unthrottled)
    assert s["links"]["1"]["sensor_side"]["dropped"] == len(big)
    # kill without restart: its lost payloads are unobserved (a SIGKILLed Sensor writes
    # no report), detected at once; the mission finished with the others
    assert kill["payloads_lost"] is None and kill["rejoined_round"] is None
    assert 0 < kill["detected_after_ms"] < 1000
    assert s["reached_goal"] and max(accepted(tmp_path).get(3, {-1})) <= 3


@pytest.mark.timeout(180)
def test_restart_actor_finishes_with_the_uninterrupted_result(tmp_path) -> None:
    config = write(tmp_path, "[mission]\nsensors = 3\n[params]\nT = 12\n")
    status, s, err = launch(tmp_path, "--config", config, "--fault", "restart-actor:round=5")
    assert status == 0, err[-3000:]
    (f,) = s["faults"]
    m = load_mission(config)
    starts = m.sensor_starts()
    ref = json.loads(json.dumps(run_episode(m.grid, m.params, method(m.method),
                                            [starts[i] for i in m.sensor_ids]).summary()))
    for key in SAME:
        assert s[key] == ref[key], key
    assert f["kind"] == "restart-actor" and f["sensor"] is None
    assert f["payloads_lost"] == 0 and f["actor_restarted_after_s"] > 0
    rec = s["runtime"]["recovery"]
    assert rec["replayed_rounds"] >= 4 and s["exit_status"]["actor"] == 0


def test_the_block_after_the_summary_line_says_each_fault(tmp_path) -> None:
    from sim.launch_fault_report import faults_block

    text = faults_block([
        {"index": 1, "kind": "kill", "sensor": 2, "round": 5, "injected_at": 1.0,
         "mechanism": "SIGKILL", "detected_after_ms": 35.2, "rejoined_round": 9,
         "payloads_lost": 0},
        {"index": 2, "kind": "restart-actor", "sensor": None, "round": 7, "injected_at": None,
         "mechanism": None, "detected_after_ms": None, "rejoined_round": None,
         "payloads_lost": None},
        {"index": 3, "kind": "drop", "sensor": 1, "round": 3, "injected_at": 2.0,
         "mechanism": "link model", "detected_after_ms": None, "rejoined_round": None,
         "payloads_lost": None, "link_model": {"offered": 4, "dropped": 2, "dropped_by": {}}},
    ])
    assert text.splitlines() == [
        "faults (3):",
        "  #1 kill Sensor 2 at round 5: via SIGKILL, detected after 35 ms, rejoined at "
        "round 9, payloads lost 0",
        "  #2 restart-actor the Actor at round 7: never injected (the mission ended first)",
        "  #3 drop Sensor 1 at round 3: via link model, link model dropped 2 of 4, "
        "payloads lost unknown",
    ]

"""``tde sim --record FILE.mcap`` and ``tde replay FILE.mcap`` (actor.recording)."""

from __future__ import annotations

import json

import pytest

from deploy.main import main

mcap_reader = pytest.importorskip("mcap.reader")

SMALL = ["--map-size", "32", "--start", "2,2", "--goal", "28,28", "--set", "T=6",
         "--sensors", "2"]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    d = tmp_path_factory.mktemp("record")
    code = main(["sim", *SMALL, "--snapshot", "3", "--record", str(d / "f.mcap"),
                 "--out", str(d / "a")])
    assert code == 0
    return d


def test_replay_gives_the_same_summary_and_figures(recorded, capsys) -> None:
    capsys.readouterr()
    assert main(["replay", str(recorded / "f.mcap"), "--out", str(recorded / "b")]) == 0
    line = capsys.readouterr().out.splitlines()[0]
    a, b = recorded / "a", recorded / "b"
    assert json.loads((a / "summary.json").read_text()) == json.loads(
        (b / "summary.json").read_text())
    assert line.startswith("tde: reached_goal=")
    pngs = sorted(p.name for p in a.glob("*.png"))
    assert "snapshot_t3.png" in pngs and "decoded.png" in pngs and "diagnosis.png" in pngs
    assert sorted(p.name for p in b.glob("*.png")) == pngs
    for name in pngs:  # drawn by the same functions from the same data
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


def test_the_file_has_foxglove_schemas_and_one_rounds_message_per_round(recorded) -> None:
    summary = json.loads((recorded / "a" / "summary.json").read_text())
    with (recorded / "f.mcap").open("rb") as f:
        s = mcap_reader.make_reader(f).get_summary()
    counts = s.statistics.channel_message_counts
    by_topic = {c.topic: (s.schemas[c.schema_id].name, c.message_encoding, counts[i])
                for i, c in s.channels.items()}
    rounds = by_topic["/tde/rounds"][2]
    assert rounds == summary["steps"] >= 1  # one round per step to the goal or T + 1
    for topic in ("/map/true", "/map/estimate", "/map/uncertainty"):
        assert by_topic[topic] == ("foxglove.Grid", "json", 1)
    assert by_topic["/scene"] == ("foxglove.SceneUpdate", "json", rounds)
    assert by_topic["/actor/fix"] == ("foxglove.LocationFix", "json", rounds)
    assert by_topic["/sensors/1/fix"][0] == "foxglove.LocationFix"
    assert by_topic["/log"][0] == "foxglove.Log"
    assert by_topic["/tde/summary"][2] == 1
    with (recorded / "f.mcap").open("rb") as f:
        msgs = [json.loads(m.data) for _, _, m in
                mcap_reader.make_reader(f).iter_messages(topics=["/tde/summary"])]
    assert msgs == [summary]


@pytest.mark.parametrize("cut", ["garbage", "truncated"])
def test_a_bad_file_is_one_line_exit_2(recorded, tmp_path, capsys, cut) -> None:
    bad = tmp_path / "bad.mcap"
    data = (recorded / "f.mcap").read_bytes()
    bad.write_bytes(b"not an mcap file\n" if cut == "garbage" else data[: len(data) // 2])
    capsys.readouterr()
    assert main(["replay", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("tde replay: error: ") and str(bad) in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_an_actor_run_records_and_replays(tmp_path) -> None:
    """``tde actor --record``: the runtime's ActorRun (in virtual time over the in-memory
    hub, two simulated Sensors) written and read back, the same summary and rounds."""
    from actor.recording import read_recording, write_recording
    from actor.runtime import run_actor
    from common.messages import sensor_presence_key
    from common.mission import Mission
    from common.transport.bus import InMemoryHub
    from common.transport.clock import VirtualClock
    from common.world import World
    from sensor.node import SensorNode
    from sensor.runtime import SimulatedBody, sensor_logic

    m = Mission(seed=1, map_size=(32, 32)).override(
        sensors=2, sets=("T=3", "start=[3, 14]", "goal=[22, 25]"))
    hub, p = InMemoryHub(), m.run_params()
    world = World(m.grid, actor_view=p.actor_view, sensor_view=p.sensor_view)
    nodes = {}
    for sid in (1, 2):
        logic, start = sensor_logic(m, sid)
        bus = hub.bus(f"sensor{sid}")
        nodes[sid] = SensorNode(logic, bus, SimulatedBody(world, start))
        bus.declare_token(sensor_presence_key(sid))

    def idle() -> None:
        for sid, node in list(nodes.items()):
            node.poll()
            if node.done:
                nodes.pop(sid).bus.close()

    run = run_actor(m, hub.bus("actor"), baseline=False, clock=VirtualClock(idle=idle))
    write_recording(tmp_path / "actor.mcap", m.grid, run.result, run.summary,
                    snapshots=[], eps=p.eps)
    rec = read_recording(tmp_path / "actor.mcap")
    assert rec.summary == json.loads(json.dumps(run.summary))
    assert rec.result.rounds == run.result.rounds and len(rec.result.rounds) >= 1
    assert rec.result.actor_path == [tuple(c) for c in run.result.actor_path]
    assert (rec.result.estimate == run.result.estimate).all()
    assert main(["replay", str(tmp_path / "actor.mcap"), "--out", str(tmp_path / "b")]) == 0
    assert (tmp_path / "b" / "decoded.png").exists()
    # a well-formed file whose summary lacks what the summary line needs: typed, exit 2
    write_recording(tmp_path / "odd.mcap", m.grid, run.result, {"runtime": 1},
                    snapshots=[], eps=p.eps)
    assert main(["replay", str(tmp_path / "odd.mcap")]) == 2


@pytest.mark.system
@pytest.mark.zenoh
def test_tde_launch_records_the_actors_episode(tmp_path) -> None:
    import subprocess
    import sys

    f = tmp_path / "l.mcap"
    run = subprocess.run([sys.executable, "-m", "deploy.main", "launch", "--sensors", "2",
                          "--set", "T=3", "--record", str(f), "--json"],
                         capture_output=True, text=True, timeout=240)
    assert run.returncode == 0, run.stderr[-3000:]
    launched = json.loads(run.stdout)
    out = subprocess.run([sys.executable, "-m", "deploy.main", "replay", str(f), "--json"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    s = json.loads(out.stdout)
    assert s["actor_path"] == launched["actor_path"] and s["cost"] == launched["cost"]
    assert s["verdicts"]["accepted"] == 2 * 4


def test_plain_runs_never_import_mcap() -> None:
    import subprocess
    import sys

    code = ("import sys; from deploy.main import build_parser; build_parser(); "
            "import sim.cli, sim.replay_cli, actor.cli; "
            "assert 'mcap' not in sys.modules and 'actor.recording' not in sys.modules")
    assert subprocess.run([sys.executable, "-c", code], timeout=120).returncode == 0

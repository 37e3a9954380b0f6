"""``tde sim --record FILE.mcap`` and ``tde replay FILE.mcap`` (actor.recording)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from deploy.main import main

mcap_reader = pytest.importorskip("mcap.reader", reason="the record extra: mcap")
pytest.importorskip("foxglove", reason="the record extra: foxglove-sdk")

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


WELL_KNOWN = {"/map/true": ("foxglove.Grid", 1), "/map/estimate": ("foxglove.Grid", 1),
              "/map/uncertainty": ("foxglove.Grid", 1), "/log": ("foxglove.Log", 2)}


def _channels(path):
    with path.open("rb") as f:
        r = mcap_reader.make_reader(f)
        s, header = r.get_summary(), r.get_header()
    counts = s.statistics.channel_message_counts
    return header, {c.topic: (s.schemas[c.schema_id], c.message_encoding, counts[i])
                    for i, c in s.channels.items()}


def test_the_sdk_wrote_the_file_with_its_schemas_and_a_round_per_round(recorded) -> None:
    summary = json.loads((recorded / "a" / "summary.json").read_text())
    header, by_topic = _channels(recorded / "f.mcap")
    assert header.library.startswith("foxglove-sdk-python/")
    rounds = by_topic["/tde/rounds"][2]
    assert rounds == summary["steps"] >= 1  # one round per step to the goal or T + 1
    expect = {**WELL_KNOWN, "/scene": ("foxglove.SceneUpdate", rounds),
              "/actor/fix": ("foxglove.LocationFix", rounds),
              "/sensors/1/fix": ("foxglove.LocationFix", rounds),
              "/sensors/2/fix": ("foxglove.LocationFix", rounds)}
    for topic, (name, n) in expect.items():  # the SDK's protobuf schemas, not a subset
        schema, encoding, count = by_topic[topic]
        assert (schema.name, schema.encoding, encoding, count) == (
            name, "protobuf", "protobuf", n), topic
        assert len(schema.data) > 100  # a FileDescriptorSet, what Foxglove decodes with
    for topic, name in (("/tde/episode", "tde.Episode"), ("/tde/rounds", "tde.Round"),
                        ("/tde/summary", "tde.Summary")):
        schema, encoding, _ = by_topic[topic]
        assert (schema.name, schema.encoding, encoding) == (name, "jsonschema", "json")
        assert json.loads(schema.data)["title"] == name
    with (recorded / "f.mcap").open("rb") as f:
        msgs = [(m.log_time, json.loads(m.data)) for _, _, m in
                mcap_reader.make_reader(f).iter_messages(topics=["/tde/summary",
                                                                 "/tde/rounds"])]
    assert msgs[-1] == (summary["steps"] * 10**9, summary)  # the end at `steps` seconds
    assert [t for t, _ in msgs[:-1]] == [r["t"] * 10**9 for _, r in msgs[:-1]]


def _decoded(path, topic: str) -> list:
    decoder = pytest.importorskip("mcap_protobuf.decoder",
                                  reason="mcap-protobuf-support (the test extra) decodes")
    with path.open("rb") as f:
        r = mcap_reader.make_reader(f, decoder_factories=[decoder.DecoderFactory()])
        return [(m.log_time, d) for _, _, m, d in r.iter_decoded_messages(topics=[topic])]


def test_the_well_known_messages_decode_with_the_files_schemas(recorded) -> None:
    """Each Foxglove topic decoded with the FileDescriptorSet stored in the file, checked
    against the episode that ``tde replay`` rebuilds (whose figures equal tde sim's)."""
    from actor.recording import read_recording
    from common.mavlink.geo import GeoFrame

    f = recorded / "f.mcap"
    rec = read_recording(f)
    x, res = rec.grid.values, rec.result
    [(t0, g)] = _decoded(f, "/map/true")
    rows, cols = x.shape
    assert (t0, g.frame_id, g.column_count, g.cell_stride, g.row_stride) == (
        0, "map", cols, 8, 8 * cols)
    assert (g.cell_size.x, g.cell_size.y, g.pose.orientation.w) == (1.0, 1.0, 1.0)
    assert [(fl.name, fl.offset, fl.type) for fl in g.fields] == [("value", 0, 8)]  # FLOAT64
    assert len(g.data) == 8 * rows * cols
    for r, c in ((0, 0), (0, cols - 1), (rows - 1, 0), (5, 17), (rows - 1, cols - 1)):
        at = r * g.row_stride + c * g.cell_stride  # row r, column c, as Foxglove reads it
        assert np.frombuffer(g.data[at: at + 8], "<f8")[0] == x[r, c]
    [(t_end, e)] = _decoded(f, "/map/estimate")
    assert t_end == res.steps * 10**9 and e.timestamp.seconds == res.steps
    assert (np.frombuffer(e.data, "<f8").reshape(rows, cols) == res.estimate).all()
    scenes = _decoded(f, "/scene")
    assert [t for t, _ in scenes] == [r.t * 10**9 for r in res.rounds]
    last = scenes[-1][1]
    ents = {en.id: en for en in last.entities}
    assert sorted(ents) == ["actor_plan", "actor_route", "sensor_1", "sensor_2"]
    route = ents["actor_route"].lines[0]
    assert route.type == 0 and route.color.b > route.color.r  # LINE_STRIP, blue
    assert [(p.x, p.y) for p in route.points] == [
        (c + 0.5, r + 0.5) for r, c in res.actor_path[: res.rounds[-1].t + 1]]
    trail = [(r.sensors[1][1] + 0.5, r.sensors[1][0] + 0.5) for r in res.rounds]
    assert [(p.x, p.y) for p in ents["sensor_1"].lines[0].points] == trail
    sphere = ents["actor_route"].spheres[0].pose.position
    assert (sphere.x, sphere.y) == (route.points[-1].x, route.points[-1].y)
    (t_fix, fix), *_ = _decoded(f, "/actor/fix")
    lat, lon = GeoFrame(map_shape=x.shape).cell_to_latlon(tuple(res.rounds[0].actor))
    assert (t_fix, fix.latitude, fix.longitude) == (res.rounds[0].t * 10**9, lat, lon)
    logs = _decoded(f, "/log")
    assert [t for t, _ in logs] == [0, res.steps * 10**9]
    assert logs[0][1].message == f"{res.method} episode on {rec.grid.source}"
    assert logs[1][1].message == (f"the Actor reached the goal: cost {res.cost:g}, "
                                  f"{res.steps} steps, {res.bits_total} bits")
    assert logs[1][1].level == 2 and logs[1][1].name == "tde"  # INFO


def _foreign(path) -> None:
    """A well-formed MCAP file that is not a tde recording: one foxglove.Log, no /tde/*."""
    import foxglove
    from foxglove import channels, messages

    ctx = foxglove.Context()
    with foxglove.open_mcap(path, allow_overwrite=True, context=ctx):
        channels.LogChannel("/log", context=ctx).log(messages.Log(message="hi"), log_time=0)


@pytest.mark.parametrize("cut", ["garbage", "truncated", "foreign", "empty"])
def test_a_bad_file_is_one_line_exit_2(recorded, tmp_path, capsys, cut) -> None:
    bad = tmp_path / "bad.mcap"
    data = (recorded / "f.mcap").read_bytes()
    if cut == "foreign":
        _foreign(bad)
    else:
        bad.write_bytes({"garbage": b"not an mcap file\n", "truncated": data[: len(data) // 2],
                         "empty": b""}[cut])
    capsys.readouterr()
    assert main(["replay", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("tde replay: error: ") and str(bad) in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    if cut == "foreign":
        assert "expected one /tde/episode message, found 0" in err


def test_without_the_sdk_recording_is_a_clear_error(recorded, tmp_path, monkeypatch) -> None:
    import importlib.util
    import sys

    from actor.recording import check_record_path, read_recording, write_recording
    from common.errors import UserError

    rec = read_recording(recorded / "f.mcap")
    monkeypatch.setitem(sys.modules, "foxglove", None)  # import foxglove: ImportError
    with pytest.raises(UserError, match=r"pip install 'tde\[record\]'"):
        write_recording(tmp_path / "g.mcap", rec.grid, rec.result, rec.summary,
                        snapshots=[], eps=rec.eps)
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "foxglove" else real(name, *a))
    with pytest.raises(UserError, match=r"foxglove-sdk .*pip install 'tde\[record\]'"):
        check_record_path(tmp_path / "h.mcap")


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


def test_plain_runs_never_import_mcap_or_the_sdk() -> None:
    import subprocess
    import sys

    code = ("import sys; from deploy.main import build_parser; build_parser(); "
            "import sim.cli, sim.replay_cli, actor.cli; "
            "assert 'mcap' not in sys.modules and 'foxglove' not in sys.modules "
            "and 'actor.recording' not in sys.modules")
    assert subprocess.run([sys.executable, "-c", code], timeout=120).returncode == 0

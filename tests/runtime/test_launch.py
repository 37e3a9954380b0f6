"""The runtime's protocol and processes: membership, deadlines, bad input, budgets, shutdown.

The first tests run the Actor and Sensor loops as threads over the in-memory
hub (fast, deterministic). The ``system`` tests start real processes over
Zenoh on loopback (free ports chosen at run time), bounded in time and always
cleaned up: a Sensor killed and restarted, garbage injected into the Actor,
SIGTERM, Ctrl-C and a time-out of ``tde launch`` with a frozen child.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from actor.runtime import run_actor
from common.bus import InMemoryHub
from common.codebook import default_codebook
from common.codec import PayloadFormat, SensorMessage, encode_message
from common.mission import LinkConfig, Mission
from sensor.runtime import SimulatedBody, run_sensor, sensor_logic
from sim.episode import run_episode
from sim.methods import method
from sim.world import World

ROOT = Path(__file__).resolve().parents[2]
system = [pytest.mark.system, pytest.mark.zenoh]


# ------------------------------------------------------------------ in-process
def start_sensor(hub: InMemoryHub, mission: Mission, sid: int, out: dict) -> threading.Thread:
    p = mission.run_params()
    world = World(mission.grid, actor_view=p.actor_view, sensor_view=p.sensor_view)

    def body() -> None:
        logic, start = sensor_logic(mission, sid)
        bus = hub.bus(f"sensor{sid}")
        out[sid] = run_sensor(mission, sid, bus, SimulatedBody(world, start), logic=logic,
                              stop=out.get(f"stop{sid}"))
        bus.close()

    th = threading.Thread(target=body, daemon=True)
    th.start()
    return th


def in_process(mission: Mission, **actor_kw):
    hub = InMemoryHub()
    reports: dict = {}
    threads = [start_sensor(hub, mission, s, reports) for s in mission.sensor_ids]
    run = run_actor(mission, hub.bus("actor"), baseline=False, **actor_kw)
    for th in threads:
        th.join(10)
    return run, reports


def small(**kw) -> Mission:
    m = Mission(seed=1, map_size=(32, 32), **kw).override(
        sensors=2, sets=("T=5", "start=[3, 14]", "goal=[22, 25]", "lambda_per_cell=0.0001"))
    m.check()
    return m


def test_a_per_round_budget_drops_what_does_not_fit_and_the_deadline_bounds_the_wait() -> None:
    m = small(link=LinkConfig(bits_per_round=400), round_deadline_s=0.2)
    t0 = time.monotonic()
    run, reports = in_process(m)
    s = run.summary
    for sid, rep in reports.items():
        assert rep.link["dropped"] == sum(8 * r.payload_bytes > 400 for r in rep.rounds)
        assert rep.link["offered_bits"] == 8 * sum(r.payload_bytes for r in rep.rounds)
        assert rep.link["delivered_bits"] == s["links"][str(sid)]["received_bits"]
    assert sum(rep.link["dropped"] for rep in reports.values()) > 0
    assert s["runtime"]["deadline_misses"] > 0
    assert time.monotonic() - t0 < 6 * 0.2 + 20  # every missed round ended at its deadline
    for sid in ("1", "2"):
        assert s["links"][sid]["round_utilisation_max"] <= 1.0


def test_fit_templates_keeps_every_payload_within_the_budget() -> None:
    m = small(link=LinkConfig(bits_per_round=400, fit_templates=True))
    run, reports = in_process(m)
    fmt = PayloadFormat.from_params(m.run_params())
    cb = default_codebook()
    allowed = [t for t in cb.thetas if 8 * fmt.payload_bytes(cb.template(t).k) <= 400]
    for rep in reports.values():
        assert rep.thetas_allowed == allowed and rep.link["dropped"] == 0
        assert {r.theta for r in rep.rounds} <= set(allowed)
    s = run.summary
    assert s["verdicts"]["accepted"] == 12 and s["runtime"]["deadline_misses"] == 0
    assert 0 < s["links"]["1"]["round_utilisation_mean"] <= s["links"]["1"][
        "round_utilisation_max"] <= 1.0


def test_late_payloads_are_stale_and_counted() -> None:
    """A 2 kbit/s link delays full-resolution payloads (1248 bits) past a 0.15 s deadline."""
    m = small(link=LinkConfig(rate_bps=2000.0, burst_bits=1300, max_delay_s=1.0),
              round_deadline_s=0.15).override(sets=("T=15",))
    run, reports = in_process(m)
    v = run.summary["verdicts"]
    assert v["stale"] > 0 and v["malformed"] == 0
    assert run.summary["rejected"] == v["stale"]
    assert run.summary["runtime"]["deadline_misses"] > 0
    for sid, rep in reports.items():  # what the shaper delivered, the Actor received
        assert rep.link["delivered_bits"] >= run.summary["links"][str(sid)]["received_bits"]


def test_garbage_forged_and_unknown_senders_never_change_the_mission() -> None:
    m = small()
    hub = InMemoryHub()
    reports: dict = {}
    threads = [start_sensor(hub, m, s, reports) for s in m.sensor_ids]
    rogue = hub.bus("rogue")
    fmt = PayloadFormat.from_params(m.run_params())
    import numpy as np

    forged = encode_message(SensorMessage(sensor_id=2, t=0, position=(10, 10), theta=10,
                                          mean=np.array([0.5]), variance=np.array([0.0])),
                            default_codebook(), fmt)
    stop = threading.Event()

    def attack() -> None:
        junk = [b"", b"\x00" * 3, b"\xff" * 40, forged[:-1], bytes(range(256))]
        i = 0
        while not stop.is_set() and i < 400:
            rogue.publish("s/1", junk[i % len(junk)])
            rogue.publish("s/1", forged)  # Sensor 2's payload under Sensor 1's key
            rogue.publish("s/77", b"hello")
            rogue.publish("s/x", b"hello")
            i += 1
            time.sleep(0.002)

    attacker = threading.Thread(target=attack, daemon=True)
    attacker.start()
    run = run_actor(m, hub.bus("actor"), baseline=False)
    stop.set()
    attacker.join(5)
    for th in threads:
        th.join(10)
    ref = run_episode(m.grid, m.params, method("tde"), list(m.sensor_starts().values()))
    s = run.summary
    assert s["actor_path"] == [list(c) for c in ref.actor_path] and s["cost"] == ref.cost
    assert s["bits_total"] == ref.bits_total
    assert s["verdicts"]["malformed"] > 0 and s["verdicts"]["forged"] > 0
    assert s["runtime"]["unknown_sender"] > 0 and s["runtime"]["receive_errors"] == 0


def test_a_sensor_that_leaves_is_dropped_and_one_that_joins_is_taken_in() -> None:
    m = Mission(seed=1, round_deadline_s=30.0).override(sensors=2, sets=("T=30",))
    hub = InMemoryHub()
    reports: dict = {"stop2": threading.Event()}
    threads = [start_sensor(hub, m, s, reports) for s in m.sensor_ids]
    events: list[dict] = []
    restarted: list[threading.Thread] = []

    def progress(info: dict) -> None:
        events.append(info)
        if info["t"] == 4:
            reports["stop2"].set()  # Sensor 2 leaves (its bus closes, its token goes)
            threads[1].join(5)
        if info["t"] == 12:
            reports.pop("stop2")
            restarted.append(start_sensor(hub, m, 2, reports))

    t0 = time.monotonic()
    run = run_actor(m, hub.bus("actor"), baseline=False, progress=progress)
    for th in [threads[0], *restarted]:
        th.join(10)
    s = run.summary
    left = [e for e in s["runtime"]["membership"] if e["event"] == "left"]
    joined = [e for e in s["runtime"]["membership"] if e["event"] == "joined"]
    assert [(e["sensor"], e["t"]) for e in left] == [(2, 5)]
    assert [e["sensor"] for e in joined] == [2] and 13 <= joined[0]["t"] <= 30
    assert s["links"]["1"]["accepted_messages"] == 31
    # rounds 0-4, then every round from the one it joined (or, when its subscription beat
    # its token to the Actor, already the round before: that payload is accepted too)
    assert s["links"]["2"]["accepted_messages"] - (5 + 31 - joined[0]["t"]) in (0, 1)
    assert s["runtime"]["deadline_misses"] == 0 and time.monotonic() - t0 < 60
    assert [e["active"] for e in events[5:joined[0]["t"]]] == [1] * (joined[0]["t"] - 5)


def test_a_sensor_gives_up_without_an_actor_and_when_the_actor_is_lost() -> None:
    m = Mission(join_timeout_s=0.3, actor_lost_s=0.3).override(sensors=1)
    hub = InMemoryHub()
    reports: dict = {}
    t0 = time.monotonic()
    start_sensor(hub, m, 1, reports).join(10)
    assert reports[1].outcome == "actor_lost" and 0.3 <= time.monotonic() - t0 < 5
    fake_actor = hub.bus("actor")
    fake_actor.declare_token("l/a")
    th = start_sensor(hub, m, 1, reports)
    time.sleep(0.6)  # longer than both limits: the Actor is there, so the Sensor stays
    assert th.is_alive()
    fake_actor.close()  # the Actor vanishes without a done plan
    th.join(10)
    assert reports[1].outcome == "actor_lost"


def test_a_flood_of_bad_payloads_does_not_flood_the_log() -> None:
    import logging

    from common.runtime_cli import RateLimit

    f = RateLimit(first=3, every=100)
    recs = [logging.LogRecord("actor.node", logging.WARNING, __file__, 1, "bad %r", ("x",), None)
            for _ in range(1000)]
    passed = [i for i, r in enumerate(recs) if f.filter(r)]
    assert passed == [0, 1, 2, 3, *range(99, 1000, 100)]
    assert "further ones" in recs[3].msg
    other = logging.LogRecord("actor.node", logging.WARNING, __file__, 1, "other", (), None)
    assert f.filter(other)  # counted per message template


# ------------------------------------------------------------------ processes
class Proc:
    """A runtime process whose stdout lines are collected; killed on cleanup if still alive."""

    def __init__(self, argv: list[str], log: Path, *, module: str = "common.runtime_cli"):
        self.log = log
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        with open(log, "ab") as f:
            self.p = subprocess.Popen([sys.executable, "-m", module, *argv], cwd=ROOT, env=env,
                                      stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=f,
                                      start_new_session=True)
        self.lines: queue.Queue = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.p.stdout is not None
        for raw in self.p.stdout:
            self.lines.put(raw.decode(errors="replace").rstrip("\n"))

    def wait_line(self, pred, timeout: float = 60.0) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                if self.p.poll() is not None and self.lines.empty():
                    break
                continue
            self.seen.append(line)
            if pred(line):
                return line
        raise AssertionError(f"no such line; status {self.p.poll()}; log:\n"
                             + self.log.read_text()[-3000:])

    def latest_round(self) -> int:
        """The highest ROUND number printed so far (reads what is queued, waits for nothing)."""
        with contextlib.suppress(queue.Empty):
            while True:
                self.seen.append(self.lines.get_nowait())
        return max((round_of(line) for line in self.seen), default=-1)

    def wait(self, timeout: float = 30.0) -> int:
        return self.p.wait(timeout=timeout)

    def kill(self) -> None:
        if self.p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.p.pid, signal.SIGKILL)
            self.p.wait(10)


@contextlib.contextmanager
def cleanup():
    procs: list[Proc] = []
    try:
        yield procs
    finally:
        for pr in procs:
            pr.kill()


def start_actor(procs, tmp_path: Path, mission_args: list[str]) -> tuple[Proc, int]:
    from common.zenoh_config import free_tcp_port

    for _ in range(4):
        port = free_tcp_port()
        a = Proc(["actor", *mission_args, "--listen", f"tcp/127.0.0.1:{port}", "--ready-lines",
                  "--no-baseline", "--out", str(tmp_path / "actor")], tmp_path / "actor.log")
        procs.append(a)
        with contextlib.suppress(AssertionError):
            a.wait_line(lambda line: line.startswith("READY"))
            return a, port
    raise AssertionError("the Actor never became ready")


def start_sensor_proc(procs, tmp_path: Path, mission_args: list[str], sid: int, port: int,
                      tag: str = "") -> Proc:
    s = Proc(["sensor", "--id", str(sid), *mission_args, "--connect", f"tcp/127.0.0.1:{port}",
              "--ready-lines", "--stats", str(tmp_path / f"sensor{sid}{tag}.json")],
             tmp_path / f"sensor{sid}{tag}.log")
    procs.append(s)
    return s


def round_of(line: str) -> int:
    return int(line.split()[1]) if line.startswith("ROUND") else -1


def mission_file(tmp_path: Path, text: str) -> list[str]:
    p = tmp_path / "mission.toml"
    p.write_text(text)
    return ["--config", str(p)]


@pytest.mark.system
@pytest.mark.zenoh
@pytest.mark.timeout(150)
def test_killed_sensor_is_dropped_restarted_one_rejoins_garbage_is_counted(tmp_path) -> None:
    from common.zenoh_bus import ZenohBus
    from common.zenoh_config import ZenohSettings, make_config

    args = mission_file(tmp_path, "[mission]\nsensors = 2\nseed = 1\nround_deadline_s = 30\n"
                                  "[params]\nT = 60\n")
    with cleanup() as procs:
        actor, port = start_actor(procs, tmp_path, args)
        s1 = start_sensor_proc(procs, tmp_path, args, 1, port)
        s2 = start_sensor_proc(procs, tmp_path, args, 2, port)
        actor.wait_line(lambda line: round_of(line) == 3)
        rogue = ZenohBus(make_config(ZenohSettings(mode="peer", connect=(
            f"tcp/127.0.0.1:{port}",))), name="rogue")
        try:
            for i in range(300):
                rogue.publish("s/1", b"\xff" * (i % 50))
                rogue.publish("s/9", b"junk")
            rogue.flush(2.0)
        finally:
            rogue.close()
        os.killpg(s2.p.pid, signal.SIGKILL)  # no goodbye: the token vanishes with the link
        s2.wait(10)
        killed_at = actor.latest_round()
        s2b = start_sensor_proc(procs, tmp_path, args, 2, port, tag="b")
        actor.wait_line(lambda line: line == "DONE", timeout=120)
        assert actor.wait() == 0 and s1.wait() == 0 and s2b.wait() == 0
    s = json.loads((tmp_path / "actor" / "summary.json").read_text())
    events = [(e["sensor"], e["event"]) for e in s["runtime"]["membership"]]
    assert events == [(2, "left"), (2, "joined")], s["runtime"]["membership"]
    left_t, joined_t = (e["t"] for e in s["runtime"]["membership"])
    # noticed at the start of the round after the one the kill interrupted
    assert 3 < left_t <= killed_at + 2 and left_t < joined_t <= 60
    assert s["runtime"]["deadline_misses"] == 0  # the dead Sensor never stalled a round
    assert s["links"]["1"]["accepted_messages"] == 61
    assert 0 < s["links"]["2"]["accepted_messages"] < 61
    assert s["verdicts"]["malformed"] > 0 and s["runtime"]["unknown_sender"] > 0
    assert s["reached_goal"] and s["runtime"]["receive_errors"] == 0
    rep2 = json.loads((tmp_path / "sensor2b.json").read_text())
    assert rep2["outcome"] == "done" and rep2["rounds"][0]["t"] in (joined_t - 1, joined_t)


@pytest.mark.system
@pytest.mark.zenoh
@pytest.mark.timeout(120)
def test_sigterm_to_the_actor_ends_the_mission_cleanly_for_everyone(tmp_path) -> None:
    args = mission_file(tmp_path, "[mission]\nsensors = 2\n[params]\nT = 500\n")
    with cleanup() as procs:
        actor, port = start_actor(procs, tmp_path, args)
        sensors = [start_sensor_proc(procs, tmp_path, args, i, port) for i in (1, 2)]
        actor.wait_line(lambda line: round_of(line) == 2)
        t0 = time.monotonic()
        actor.p.send_signal(signal.SIGTERM)
        assert actor.wait(20) == 3  # interrupted
        assert [s.wait(20) for s in sensors] == [0, 0]
        assert time.monotonic() - t0 < 15
    s = json.loads((tmp_path / "actor" / "summary.json").read_text())
    assert s["runtime"]["interrupted"] and not s["reached_goal"]
    for i in (1, 2):
        rep = json.loads((tmp_path / f"sensor{i}.json").read_text())
        assert rep["outcome"] == "done"
        # no lost last message: every payload a Sensor sent reached the Actor
        assert rep["wire"]["payload_bytes"] == s["links"][str(i)]["received_bits"] // 8


def our_processes(marker: str) -> list[int]:
    """Pids whose command line mentions ``marker`` (this test's own folder)."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if marker in cmd:
            pids.append(int(d.name))
    return pids


def launch(tmp_path: Path, *args: str) -> Proc:
    return Proc(["launch", *args], tmp_path / "launch.log")


@pytest.mark.system
@pytest.mark.zenoh
@pytest.mark.timeout(150)
def test_tde_launch_prints_the_tde_sim_summary_with_budgets_and_leaves_nothing(tmp_path) -> None:
    args = mission_file(tmp_path, "[mission]\nsensors = 3\n[params]\nT = 5\n"
                                  "[link]\nrate_bps = 64000\nburst_bits = 8192\n"
                                  "bits_per_round = 1024\nfit_templates = true\n")
    out = tmp_path / "run"
    with cleanup() as procs:
        la = launch(tmp_path, *args, "--seed", "2", "--out", str(out), "--json",
                    "--snapshot", "2,5")
        procs.append(la)
        line = la.wait_line(lambda text: text.startswith("{"), timeout=140)
        assert la.wait() == 0
    s = json.loads(line)
    for key in ("reached_goal", "cost", "uninformed_cost", "cost_ratio", "bits_total",
                "bits_per_sensor", "actor_path", "steps", "uplink_bytes", "downlink_bytes",
                "rejected", "sensor_starts", "seed", "map", "start", "goal", "method"):
        assert key in s, key
    assert s["actor_path"][0] == [6, 29] and s["reached_goal"] and s["seed"] == 2
    assert sum(s["bits_per_sensor"].values()) == s["bits_total"]
    assert s["verdicts"]["accepted"] == 3 * 6
    for sid in ("1", "2", "3"):
        link = s["links"][sid]
        assert link["budget"]["bits_per_round"] == 1024
        assert 0 < link["round_utilisation_max"] <= 1.0 and link["rate_utilisation"] > 0
        assert link["sensor_side"]["dropped"] == 0
        assert link["sensor_side"]["delivered_bits"] == link["received_bits"]
        assert s["sensors"][sid]["exit_status"] == 0
    assert (out / "snapshot_t5.png").stat().st_size > 1000 and (out / "decoded.png").exists()
    assert json.loads((out / "summary.json").read_text())["sensors"]["1"]["outcome"] == "done"
    progress = (tmp_path / "launch.log").read_text()
    assert "launch: round 5" in progress
    assert our_processes(str(out)) == []


@pytest.mark.system
@pytest.mark.zenoh
@pytest.mark.timeout(120)
def test_ctrl_c_on_tde_launch_stops_every_child(tmp_path) -> None:
    out = tmp_path / "run"
    with cleanup() as procs:
        la = launch(tmp_path, "--sensors", "2", "--set", "T=500", "--out", str(out))
        procs.append(la)
        deadline = time.monotonic() + 60
        while "launch: round 2 " not in (tmp_path / "launch.log").read_text():
            assert time.monotonic() < deadline and la.p.poll() is None
            time.sleep(0.1)
        assert len(our_processes(str(out))) >= 4  # launcher, Actor, 2 Sensors
        la.p.send_signal(signal.SIGINT)
        assert la.wait(40) == 130
    assert our_processes(str(out)) == []
    s = json.loads((out / "summary.json").read_text())  # the Actor's partial summary
    assert s["runtime"]["interrupted"]


@pytest.mark.system
@pytest.mark.zenoh
@pytest.mark.timeout(120)
def test_a_frozen_sensor_is_dropped_and_a_hung_launch_is_killed_at_its_timeout(tmp_path) -> None:
    out = tmp_path / "run"
    with cleanup() as procs:
        la = launch(tmp_path, "--sensors", "2", "--set", "T=500", "--out", str(out),
                    "--timeout", "9")
        procs.append(la)
        deadline = time.monotonic() + 60
        while "launch: round 2 " not in (tmp_path / "launch.log").read_text():
            assert time.monotonic() < deadline and la.p.poll() is None
            time.sleep(0.1)
        frozen = [p for p in our_processes(str(out)) if b"--id\x001\x00" in
                  Path(f"/proc/{p}/cmdline").read_bytes()]
        assert len(frozen) == 1
        os.kill(frozen[0], signal.SIGSTOP)  # it neither answers nor dies
        t0 = time.monotonic()
        assert la.wait(60) == 2  # the time-out is an error
        assert time.monotonic() - t0 < 40
    assert our_processes(str(out)) == []
    assert "did not finish within --timeout" in (tmp_path / "launch.log").read_text()
    s = json.loads((out / "summary.json").read_text())
    assert (1, "left") in [(e["sensor"], e["event"]) for e in s["runtime"]["membership"]]


def descendants(pid: int) -> set[int]:
    """Every live process below ``pid`` (children, grandchildren, ...), from /proc."""
    parent_of: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            with contextlib.suppress(OSError, ValueError, IndexError):
                stat = (d / "stat").read_text()
                parent_of[int(d.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    found, frontier = set(), {pid}
    while frontier:
        frontier = {c for c, p in parent_of.items() if p in frontier} - found
        found |= frontier
    return found


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.system
@pytest.mark.zenoh
@pytest.mark.timeout(150)
def test_a_sigkilled_launcher_leaves_no_actor_sensor_or_vehicle_behind(tmp_path) -> None:
    """The children watch their parent (--exit-with-parent), vehicles included; --log
    reaches the Actor, whose payload log holds the rounds so far."""
    out = tmp_path / "run"
    plog = tmp_path / "payload.log"
    with cleanup() as procs:
        la = launch(tmp_path, "--sensors", "2", "--vehicles", "--set", "T=500",
                    "--out", str(out), "--log", str(plog))
        procs.append(la)
        deadline = time.monotonic() + 90
        while "launch: round 2 " not in (tmp_path / "launch.log").read_text():
            assert time.monotonic() < deadline and la.p.poll() is None
            time.sleep(0.1)
        children = descendants(la.p.pid)
        commands = [Path(f"/proc/{c}/cmdline").read_bytes() for c in children if alive(c)]
        assert sum(b"sim.vehicle.cli" in c for c in commands) == 2, commands
        assert sum(b"runtime_cli\x00sensor" in c for c in commands) == 2, commands
        assert sum(b"runtime_cli\x00actor" in c for c in commands) == 1, commands
        la.p.send_signal(signal.SIGKILL)
        la.p.wait(10)
        deadline = time.monotonic() + 20
        while (left := [c for c in children if alive(c)]) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert left == [], [Path(f"/proc/{c}/cmdline").read_bytes() for c in left]
    assert plog.stat().st_size > 0


@pytest.mark.system
@pytest.mark.zenoh
@pytest.mark.timeout(150)
def test_actor_and_sensors_as_clients_behind_a_router_equal_run_episode(tmp_path) -> None:
    """docs/runtime.md's router topology: a Python Zenoh router (deploy/router.json5),
    the Actor and two Sensors in client mode connected only to it. The mission is the
    in-process episode: same path, cost, steps and bits."""
    from common.mission import load_mission
    from common.zenoh_config import free_tcp_port

    args = mission_file(tmp_path, "[mission]\nsensors = 2\nseed = 4\nround_deadline_s = 30\n"
                                  "[params]\nT = 6\n")
    port = free_tcp_port()
    router_ep = f"tcp/127.0.0.1:{port}"
    client = ["--mode", "client", "--connect", router_ep]
    with cleanup() as procs:
        router = Proc([str(ROOT / "deploy" / "router.json5"), "--listen", router_ep],
                      tmp_path / "router.log", module="common.zenoh_bus")
        procs.append(router)
        deadline = time.monotonic() + 30
        while True:  # the router is up once its port accepts connections
            with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), 1):
                break
            assert router.p.poll() is None, (tmp_path / "router.log").read_text()
            assert time.monotonic() < deadline, "the router never listened"
            time.sleep(0.1)
        actor = Proc(["actor", *args, *client, "--ready-lines", "--no-baseline", "--json",
                      "--out", str(tmp_path / "actor")], tmp_path / "actor.log")
        procs.append(actor)
        actor.wait_line(lambda line: line.startswith("READY"))
        sensors = [Proc(["sensor", "--id", str(sid), *args, *client, "--ready-lines"],
                        tmp_path / f"sensor{sid}.log") for sid in (1, 2)]
        procs.extend(sensors)
        actor.wait_line(lambda line: line == "DONE", timeout=120)
        assert actor.wait() == 0 and all(s.wait() == 0 for s in sensors)
    s = json.loads((tmp_path / "actor" / "summary.json").read_text())
    mission = load_mission(Path(args[args.index("--config") + 1]))
    starts = mission.sensor_starts()
    ref = run_episode(mission.grid, mission.params, method(mission.method),
                      [starts[sid] for sid in mission.sensor_ids])
    assert s["actor_path"] == [list(c) for c in ref.actor_path]
    assert s["cost"] == ref.cost and s["steps"] == ref.steps
    assert s["bits_total"] == ref.bits_total
    assert s["verdicts"]["accepted"] == 2 * 7

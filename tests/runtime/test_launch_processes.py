"""The runtime as real processes over Zenoh on loopback (markers ``system``, ``zenoh``).

Free ports are chosen at run time; every test is bounded in time and always cleans up:
a Sensor killed and restarted, garbage injected into the Actor, SIGTERM, Ctrl-C and a
time-out of ``tde launch`` with a frozen child, a SIGKILLed launcher, the router topology.
The in-process tests (threads over the in-memory hub) are in test_launch.py; the process
helpers in launch_helpers.py.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import time
from pathlib import Path

import pytest

from common.methods import method
from sim.episode import run_episode
from tests.runtime.launch_helpers import (
    PACED_LINK,
    ROOT,
    Proc,
    alive,
    cleanup,
    descendants,
    launch,
    mission_file,
    our_processes,
    round_of,
    start_actor,
    start_sensor_proc,
    wait_for_round,
)


@pytest.mark.system
@pytest.mark.zenoh
@pytest.mark.timeout(150)
def test_killed_sensor_is_dropped_restarted_one_rejoins_garbage_is_counted(tmp_path) -> None:
    from common.transport.zenoh.bus import ZenohBus
    from common.transport.zenoh.config import ZenohSettings, make_config

    # paced, so the kill and the restart land while the Sensors still explore (unpaced, all
    # 31 rounds can be over before the garbage below is even flushed); an inbox that holds
    # all 600 messages of garbage: with the default 256 an Actor slowed by a loaded machine
    # drops the overflow, a real payload among it (inbox_dropped), and a round then waits
    # for its deadline
    args = mission_file(tmp_path, "[mission]\nsensors = 2\nseed = 1\nround_deadline_s = 30\n"
                                  "inbox_capacity = 2048\n[params]\nT = 30\n" + PACED_LINK)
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
        killed_at = actor.latest_round()
        assert killed_at < 20, "the kill must land while the Sensors explore (T = 30)"
        t_kill = time.monotonic()  # CLOCK_MONOTONIC: the same clock as the Actor's "at"
        os.killpg(s2.p.pid, signal.SIGKILL)  # no goodbye: the token vanishes with the link
        s2.wait(10)
        s2b = start_sensor_proc(procs, tmp_path, args, 2, port, tag="b")
        actor.wait_line(lambda line: line == "DONE", timeout=120)
        assert actor.wait() == 0 and s1.wait() == 0 and s2b.wait() == 0
    s = json.loads((tmp_path / "actor" / "summary.json").read_text())
    events = [(e["sensor"], e["event"]) for e in s["runtime"]["membership"]]
    assert events == [(2, "left"), (2, "joined")], s["runtime"]["membership"]
    left, joined = s["runtime"]["membership"]
    left_t, joined_t = left["t"], joined["t"]
    # ROUND lines are printed at a round's end, and a round or two may be under way when
    # the kill lands, so the round it is noticed in is not pinned; what matters is that
    # the lost token, not the 30 s round deadline, dropped it
    assert killed_at < left_t < joined_t <= 30
    assert 0 < left["at"] - t_kill < 10.0, (left["at"], t_kill)
    assert s["runtime"]["deadline_misses"] == 0  # the dead Sensor never stalled a round
    assert s["links"]["1"]["accepted_messages"] == 31
    assert 0 < s["links"]["2"]["accepted_messages"] < 31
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
        # a clean run: no plan rejected or stale, nothing to diagnose
        assert (s["sensors"][sid]["rejected_plans"], s["sensors"][sid]["stale_plans"],
                s["sensors"][sid]["diagnosis"]) == (0, 0, [])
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
        wait_for_round(tmp_path, la, 2, timeout=60)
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
        wait_for_round(tmp_path, la, 2, timeout=60)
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
        wait_for_round(tmp_path, la, 2, timeout=90)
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
    from common.transport.zenoh.endpoints import free_tcp_port

    args = mission_file(tmp_path, "[mission]\nsensors = 2\nseed = 4\nround_deadline_s = 30\n"
                                  "[params]\nT = 6\n")
    port = free_tcp_port()
    router_ep = f"tcp/127.0.0.1:{port}"
    client = ["--mode", "client", "--connect", router_ep]
    with cleanup() as procs:
        router = Proc([str(ROOT / "deploy" / "router.json5"), "--listen", router_ep],
                      tmp_path / "router.log", module="common.transport.zenoh.bus")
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

"""Fault injection with real processes over Zenoh on loopback (markers system, zenoh).

Each test starts the Actor and two Sensors as processes (free ports), injects one
fault, checks what the system did, and measures detection and recovery times on the
system-wide monotonic clock (the Actor stamps its membership events and mid-round
drops with ``time.monotonic()``). Every test prints ``MEASURE`` lines (run with
``-s``); docs/faults.md tabulates them. Processes are always killed on the way out.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from actor.payload_log import logged_rounds, read_log
from common.codebook import default_codebook
from common.codec import PayloadFormat, SensorMessage, encode_message
from common.methods import method
from common.mission import load_mission
from sim.episode import run_episode
from tests.runtime.launch_helpers import Proc, cleanup, mission_file, round_of, start_sensor_proc

pytestmark = [pytest.mark.system, pytest.mark.zenoh]

SMALL = ("[mission]\nsensors = 2\nseed = 1\nmap_size = 32\nround_deadline_s = {deadline}\n"
         "[params]\nT = {T}\nstart = [3, 14]\ngoal = [22, 25]\nlambda_per_cell = 0.0001\n")
SAME = ("actor_path", "cost", "steps", "bits_total", "bits_per_sensor", "uplink_bytes",
        "downlink_bytes", "reached_goal")


def measure(name: str, **values: float) -> None:
    print(f"MEASURE {name} " + " ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}"
                                        for k, v in values.items()))


def reference(args: list[str]) -> dict:
    m = load_mission(args[1])
    starts = m.sensor_starts()
    res = run_episode(m.grid, m.params, method(m.method), [starts[s] for s in m.sensor_ids])
    return json.loads(json.dumps(res.summary()))


def actor_proc(procs, tmp_path: Path, args: list[str], port: int, *extra: str,
               tag: str = "") -> Proc:
    a = Proc(["actor", *args, "--listen", f"tcp/127.0.0.1:{port}", "--ready-lines",
              "--no-baseline", "--out", str(tmp_path / f"actor{tag}"), *extra],
             tmp_path / f"actor{tag}.log")
    procs.append(a)
    a.wait_line(lambda line: line.startswith("READY"), timeout=30)
    return a


def free_port() -> int:
    from common.transport.zenoh.endpoints import free_tcp_port

    return free_tcp_port()


def summary(tmp_path: Path, tag: str = "") -> dict:
    return json.loads((tmp_path / f"actor{tag}" / "summary.json").read_text())


def timing(tmp_path: Path, tag: str = "") -> list[dict]:
    return json.loads((tmp_path / f"actor{tag}" / "timing.json").read_text())


def first_drop(tmp_path: Path, sid: int, after: float) -> float:
    """When the Actor first dropped Sensor ``sid`` after ``after`` (monotonic s)."""
    times = [r["dropped"][str(sid)] for r in timing(tmp_path) if str(sid) in r["dropped"]]
    times += [e["at"] for e in summary(tmp_path)["runtime"]["membership"]
              if e["sensor"] == sid and e["event"] == "left"]
    times = [x for x in times if x >= after]
    assert times, "the Actor never dropped the Sensor"
    return min(times)


def sensors(procs, tmp_path, args, port) -> list[Proc]:
    return [start_sensor_proc(procs, tmp_path, args, i, port) for i in (1, 2)]


@contextlib.contextmanager
def two_sensor_mission(tmp_path: Path, mission_text: str) -> Iterator[tuple[Proc, Proc, Proc]]:
    """The Actor and Sensors 1 and 2 as processes on a free port, the mission at round 2.

    Yields (actor, s1, s2); every process is killed on the way out.
    """
    args = mission_file(tmp_path, mission_text)
    port = free_port()
    with cleanup() as procs:
        actor = actor_proc(procs, tmp_path, args, port)
        s1, s2 = sensors(procs, tmp_path, args, port)
        actor.wait_line(lambda line: round_of(line) == 2, timeout=40)
        yield actor, s1, s2


# ------------------------------------------------------------------ the Actor restarted
@pytest.mark.timeout(60)
def test_actor_killed_before_a_plan_goes_out_resumes_with_the_uninterrupted_result(
        tmp_path, monkeypatch) -> None:
    args = mission_file(tmp_path, SMALL.format(deadline=10, T=8))
    log_file, port = tmp_path / "actor.plog", free_port()
    with cleanup() as procs:
        monkeypatch.setenv("TDE_FAULT_ACTOR_CRASH", "begin:4")  # SIGKILLs itself there
        a1 = actor_proc(procs, tmp_path, args, port, "--log", str(log_file), tag="1")
        monkeypatch.delenv("TDE_FAULT_ACTOR_CRASH")
        ss = sensors(procs, tmp_path, args, port)
        assert a1.wait(40) == -signal.SIGKILL
        killed = time.monotonic()
        before = logged_rounds(read_log(log_file))
        a2 = actor_proc(procs, tmp_path, args, port, "--log", str(log_file))
        first = a2.wait_line(lambda line: line.startswith("ROUND"), timeout=30)
        resumed = time.monotonic()
        a2.wait_line(lambda line: line == "DONE", timeout=40)
        assert a2.wait(10) == 0 and [s.wait(15) for s in ss] == [0, 0]
    s, ref = summary(tmp_path), reference(args)
    for key in SAME:
        assert s[key] == ref[key], key
    rec = s["runtime"]["recovery"]
    assert before[-1].t == 4 and before[-1].position is None and before[-1].payloads == ()
    assert rec["replayed_rounds"] == 4 and rec["open_round"] == 4
    assert round_of(first) == 4 and s["runtime"]["deadline_misses"] == 0
    measure("actor_restart_clean", restart_to_first_round_s=resumed - killed,
            replay_s=rec["replay_s"], replayed_rounds=rec["replayed_rounds"])


@pytest.mark.timeout(60)
def test_actor_sigkilled_mid_round_loses_nothing_it_accepted(tmp_path) -> None:
    args = mission_file(tmp_path, SMALL.format(deadline=3, T=10))
    log_file, port = tmp_path / "actor.plog", free_port()
    with cleanup() as procs:
        a1 = actor_proc(procs, tmp_path, args, port, "--log", str(log_file), tag="1")
        ss = sensors(procs, tmp_path, args, port)
        a1.wait_line(lambda line: round_of(line) == 3, timeout=40)
        time.sleep(0.05)  # inside round 4: planning, publishing or waiting for payloads
        os.killpg(a1.p.pid, signal.SIGKILL)
        a1.wait(10)
        killed = time.monotonic()
        accepted_before = {(r.t, k, p) for r in logged_rounds(read_log(log_file))
                           for k, p in r.payloads}
        a2 = actor_proc(procs, tmp_path, args, port, "--log", str(log_file))
        a2.wait_line(lambda line: line.startswith("ROUND"), timeout=30)
        resumed = time.monotonic()
        a2.wait_line(lambda line: line == "DONE", timeout=40)
        assert a2.wait(10) == 0 and [s.wait(15) for s in ss] == [0, 0]
    s, ref = summary(tmp_path), reference(args)
    final = logged_rounds(read_log(log_file))
    accepted_after = {(r.t, k, p) for r in final for k, p in r.payloads}
    assert accepted_before and accepted_before <= accepted_after
    assert s["verdicts"]["accepted"] == len(accepted_after)
    assert s["reached_goal"] and s["runtime"]["recovery"]["replayed_rounds"] >= 3
    same = all(s[key] == ref[key] for key in SAME)
    lost = 2 * 11 - len(accepted_after)  # T + 1 = 11 rounds, 2 Sensors
    measure("actor_restart_sigkill", restart_to_first_round_s=resumed - killed,
            identical=same, payloads_lost_in_flight=lost,
            deadline_misses=s["runtime"]["deadline_misses"])
    # a Sensor answers the re-sent plan of the open round with the payload it already
    # sent, so nothing in flight at the kill is lost and the result is the reference's
    assert lost == 0 and same


# ------------------------------------------------------------------ Sensors
@pytest.mark.timeout(60)
def test_a_sigkilled_sensor_is_noticed_within_a_second(tmp_path) -> None:
    with two_sensor_mission(tmp_path, SMALL.format(deadline=10, T=10)) as (actor, s1, s2):
        killed = time.monotonic()
        os.killpg(s2.p.pid, signal.SIGKILL)
        actor.wait_line(lambda line: line == "DONE", timeout=40)
        assert actor.wait(10) == 0 and s1.wait(15) == 0
    s = summary(tmp_path)
    detect = first_drop(tmp_path, 2, killed) - killed
    assert detect < 1.0 and s["reached_goal"] and s["runtime"]["deadline_misses"] == 0
    assert s["links"]["1"]["accepted_messages"] == 11
    measure("sensor_sigkill", detection_s=detect)


@pytest.mark.timeout(60)
def test_a_frozen_sensor_is_dropped_within_two_seconds_and_taken_back(tmp_path) -> None:
    mission_text = SMALL.format(deadline=10, T=40) + "[network]\nlease_ms = 1000\n"
    with two_sensor_mission(tmp_path, mission_text) as (actor, s1, s2):
        stopped = time.monotonic()
        os.kill(s2.p.pid, signal.SIGSTOP)
        # resume as soon as the Actor runs a round without it (ROUND t ACTIVE ...), so the
        # Sensor comes back while the mission is still running, whatever the machine's load
        actor.wait_line(lambda line: line.startswith("ROUND ") and line.split()[2] == "1",
                        timeout=20)
        resumed = time.monotonic()
        os.kill(s2.p.pid, signal.SIGCONT)
        actor.wait_line(lambda line: line == "DONE", timeout=50)
        assert actor.wait(10) == 0 and s1.wait(15) == 0 and s2.wait(15) == 0
    s = summary(tmp_path)
    detect = first_drop(tmp_path, 2, stopped) - stopped
    back = [e for e in s["runtime"]["membership"]
            if e["sensor"] == 2 and e["event"] == "joined" and e["at"] > resumed]
    assert detect < 2.0 and back, s["runtime"]["membership"]
    rejoin = back[0]["at"] - resumed
    after = [r for r in timing(tmp_path) if r["t"] >= back[0]["t"] and "2" in r["arrivals"]]
    assert after, "the thawed Sensor contributed nothing after it was taken back"
    assert s["reached_goal"]
    measure("sensor_sigstop", detection_s=detect, rejoin_after_sigcont_s=rejoin,
            first_payload_after_sigcont_s=after[0]["published_at"] + after[0]["arrivals"]["2"]
            - resumed)


# ------------------------------------------------------------------ bad payloads
@pytest.mark.timeout(60)
def test_forged_malformed_and_truncated_payloads_are_rejected_and_counted(tmp_path) -> None:
    from common.transport.zenoh.bus import ZenohBus
    from common.transport.zenoh.config import ZenohSettings, make_config

    args = mission_file(tmp_path, SMALL.format(deadline=10, T=10))
    m = load_mission(args[1])
    fmt = PayloadFormat.from_params(m.run_params())
    good = encode_message(SensorMessage(sensor_id=2, t=0, position=(10, 10), theta=10,
                                        mean=np.array([0.5]), variance=np.array([0.0])),
                          default_codebook(), fmt)
    garbage = [b"\xff" * 40, b"\x00" * 3, b"", bytes(range(200))]
    truncated = [good[:n] for n in range(1, len(good))]
    port = free_port()
    with cleanup() as procs:
        actor = actor_proc(procs, tmp_path, args, port)
        ss = sensors(procs, tmp_path, args, port)
        actor.wait_line(lambda line: round_of(line) == 2, timeout=40)
        rogue = ZenohBus(make_config(ZenohSettings(mode="peer", connect=(
            f"tcp/127.0.0.1:{port}",))), name="rogue")
        try:
            # wait for a flush round trip answered by another node (the Actor): then the
            # link is up and the Actor's subscription is known here, whatever the load
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline:
                if rogue.flush(1.0) and set(rogue.last_flush_acks) - {"rogue"}:
                    break
                time.sleep(0.05)
            assert set(rogue.last_flush_acks) - {"rogue"}, "the rogue peer never reached the Actor"
            sent_at = time.monotonic()
            for payload in (*garbage, *truncated):
                rogue.publish("s/1", payload)
            for _ in range(5):
                rogue.publish("s/1", good)  # Sensor 2's payload under Sensor 1's key
            rogue.publish("s/9", b"junk")
            rogue.flush(2.0)
        finally:
            rogue.close()
        actor.wait_line(lambda line: line == "DONE", timeout=40)
        assert actor.wait(10) == 0 and [s.wait(15) for s in ss] == [0, 0]
    s, ref = summary(tmp_path), reference(args)
    v = s["verdicts"]
    assert v["malformed"] == len(garbage) + len(truncated)
    assert v["forged"] == 5 and s["runtime"]["unknown_sender"] == 1
    assert v["accepted"] == 2 * 11 and s["runtime"]["receive_errors"] == 0
    for key in ("actor_path", "cost", "bits_total", "bits_per_sensor"):
        assert s[key] == ref[key], key  # the mission never saw them
    measure("forged_malformed", injected=len(garbage) + len(truncated) + 6,
            malformed=v["malformed"], forged=v["forged"], unknown=1,
            injection_s=time.monotonic() - sent_at)

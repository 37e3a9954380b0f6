"""``tde view`` as a real Zenoh peer: started before the Actor, it waits; it follows a
mission of ``tde actor`` and three ``tde sensor`` processes round by round, ends with the
Actor's summary, picks up a second Actor on the same endpoint, and stops on SIGTERM."""

from __future__ import annotations

import json
import signal
import time
import urllib.request
from pathlib import Path

import pytest

from common.transport.zenoh.endpoints import free_tcp_port
from sim.viewer.process import start_viewer
from tests.runtime.launch_helpers import (
    PACED_LINK,
    Proc,
    cleanup,
    mission_file,
    start_sensor_proc,
)

pytestmark = [pytest.mark.zenoh, pytest.mark.system, pytest.mark.slow]


def state(url: str) -> dict:
    with urllib.request.urlopen(url + "state", timeout=10) as r:
        return json.load(r)


def actor(procs, tmp: Path, margs: list[str], port: int, tag: str) -> Proc:
    a = Proc(["actor", *margs, "--listen", f"tcp/127.0.0.1:{port}", "--ready-lines",
              "--no-baseline", "--out", str(tmp / f"actor{tag}")], tmp / f"actor{tag}.log")
    procs.append(a)
    a.wait_line(lambda line: line.startswith("READY"))
    return a


def follow(url: str, timeout: float = 240.0, *, new: bool = False) -> tuple[dict, list[int]]:
    """Poll the viewer until it says the mission ended (``new``: a new mission, after an
    ended one); its last state and the rounds seen."""
    seen: list[int] = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        s = state(url)
        if new and "new_mission" not in [e["event"] for e in s["events"]]:
            time.sleep(0.2)
            continue
        if s["status"]["phase"] == "running" and s["status"]["t"] not in seen:
            seen.append(s["status"]["t"])
        if s["status"]["phase"] == "ended":
            return s, seen
        time.sleep(0.2)
    raise AssertionError(f"the viewer never saw the end; rounds seen {seen}")


def test_the_viewer_follows_missions_of_real_processes(tmp_path) -> None:
    margs = mission_file(tmp_path, "[mission]\nsensors = 3\n[params]\nT = 20\n" + PACED_LINK)
    port = free_tcp_port()
    with cleanup() as procs, open(tmp_path / "view.log", "ab") as vlog, start_viewer(
            [f"tcp/127.0.0.1:{port}"], config=margs[1], stderr=vlog) as viewer:
        assert viewer.url.startswith("http://127.0.0.1:")
        first = state(viewer.url)
        assert first["status"]["phase"] == "waiting" and not first["status"]["actor_present"]
        a = actor(procs, tmp_path, margs, port, "")
        for sid in (1, 2, 3):
            start_sensor_proc(procs, tmp_path, margs, sid, port)
        end, seen = follow(viewer.url)
        assert a.wait(60) == 0
        summary = json.loads((tmp_path / "actor" / "summary.json").read_text())
        assert len(seen) >= 3 and seen == sorted(seen)  # rounds advancing, in order
        assert end["status"]["end"]["steps"] == summary["steps"]
        assert end["status"]["end"]["cost"] == pytest.approx(summary["cost"], abs=1e-12)
        assert end["status"]["end"]["bits_total"] == summary["bits_total"]
        assert end["route"] == summary["actor_path"] and end["route"][-1] == summary["goal"]
        assert end["status"]["t"] == summary["steps"] - 1
        assert end["status"]["truth"] == "mission"
        for link in end["links"]:
            accepted = sum(row[2] for row in link["rounds"])
            assert accepted == summary["links"][str(link["id"])]["accepted_bits"]
        events = [e["event"] for e in end["events"]]
        assert events.count("started") == 3 and events[0] in ("mission_ended", "token_gone")
        assert end["status"]["malformed"] == {"v": 0, "p": 0, "s": 0}

        # a second mission on the same endpoint: the viewer takes it as a new one
        margs2 = mission_file(tmp_path, "[mission]\nsensors = 1\n[params]\nT = 3\n")
        a2 = actor(procs, tmp_path, margs2, port, "2")
        start_sensor_proc(procs, tmp_path, margs2, 1, port, tag="b")
        end2, _ = follow(viewer.url, new=True)
        assert a2.wait(60) == 0
        summary2 = json.loads((tmp_path / "actor2" / "summary.json").read_text())
        assert end2["status"]["end"]["steps"] == summary2["steps"]
        assert [s["id"] for s in end2["sensors"]] == [1]

        viewer.process.send_signal(signal.SIGTERM)
        assert viewer.process.wait(20) == 0
    log = (tmp_path / "view.log").read_text()
    assert "waiting for the Actor" in log and "the mission ended after" in log

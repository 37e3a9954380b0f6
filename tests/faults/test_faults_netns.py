"""Fault injection across network namespaces (markers system, zenoh, netns; needs root).

The Actor and each Sensor run in their own namespace (deploy/netns.py), each with the
json5 config of deploy/ as written for several machines (explicit endpoints, no
multicast): the Actor with ``deploy/actor.json5`` (listens on tcp/0.0.0.0:7447), each
Sensor with ``deploy/sensor.json5 --connect tcp/<actor address>:7447``. Faults: 10 %
packet loss on every Sensor link (iptables), and one Sensor partitioned for 10 s then
healed. Without namespace support the tests skip (fail under CI=true): the ``netns_ok``
fixture of tests/netns_helpers.py, shared with tests/deploy/test_netns.py. Prints
``MEASURE`` lines (run with ``-s``).
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from deploy.netns import EmulatedNetwork, LinkSpec
from tests import netns_helpers
from tests.netns_helpers import ROOT
from tests.runtime.launch_helpers import PACED_LINK, Proc, mission_file, round_of

pytestmark = [pytest.mark.system, pytest.mark.zenoh, pytest.mark.netns]

netns_ok = netns_helpers.netns_ok  # the shared fixture (pytest finds fixtures by name)

ACTOR_CONF = ROOT / "deploy" / "actor.json5"
SENSOR_CONF = ROOT / "deploy" / "sensor.json5"


class NsProc(Proc):
    """A runtime process inside one host's namespace (``ip netns exec`` execs it: same pid)."""

    def __init__(self, net: EmulatedNetwork, host: str, argv: list[str], log: Path) -> None:
        self.log = log
        env = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1",
               "OMP_NUM_THREADS": "1"}
        with open(log, "ab") as f:
            self.p = net.run(host, [sys.executable, "-m", "sim.runtime_cli", *argv], cwd=ROOT,
                             env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                             stderr=f, start_new_session=True)
        self.lines: queue.Queue = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()


def with_lease(tmp_path: Path, conf: Path, lease_ms: int) -> Path:
    """A copy of a shipped json5 file with another ``transport/link/tx/lease``."""
    text = conf.read_text()
    assert "lease: 1000," in text
    out = tmp_path / f"{conf.stem}-lease{lease_ms}.json5"
    out.write_text(text.replace("lease: 1000,", f"lease: {lease_ms},"))
    return out


def start_mission(net: EmulatedNetwork, tmp_path: Path, args: list[str], sensors: int,
                  *, lease_ms: int | None = None) -> tuple[NsProc, list[NsProc]]:
    actor_conf, sensor_conf = ACTOR_CONF, SENSOR_CONF
    if lease_ms is not None:
        actor_conf = with_lease(tmp_path, ACTOR_CONF, lease_ms)
        sensor_conf = with_lease(tmp_path, SENSOR_CONF, lease_ms)
    actor = NsProc(net, "actor", ["actor", *args, "--zenoh-config", str(actor_conf),
                                  "--ready-lines", "--no-baseline", "--out",
                                  str(tmp_path / "actor")], tmp_path / "actor.log")
    actor.wait_line(lambda line: line.startswith("READY"), timeout=30)
    endpoint = f"tcp/{net.address('actor')}:7447"
    ss = [NsProc(net, f"s{i}", ["sensor", "--id", str(i), *args, "--zenoh-config",
                                str(sensor_conf), "--connect", endpoint, "--ready-lines",
                                "--stats", str(tmp_path / f"sensor{i}.json")],
                 tmp_path / f"sensor{i}.log") for i in range(1, sensors + 1)]
    return actor, ss


@contextlib.contextmanager
def network(links: dict[str, LinkSpec], sensors: int = 2):
    hosts = ("actor", *(f"s{i}" for i in range(1, sensors + 1)))
    procs: list[Proc] = []
    with EmulatedNetwork("tdeflt", hosts=hosts, links=links) as net:
        try:
            yield net, procs
        finally:
            for p in procs:
                p.kill()


def summary(tmp_path: Path) -> dict:
    return json.loads((tmp_path / "actor" / "summary.json").read_text())


def measure(name: str, **values) -> None:
    print(f"MEASURE {name} " + " ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}"
                                        for k, v in values.items()))


SMALL = ("[mission]\nsensors = 2\nseed = 1\nmap_size = 32\nround_deadline_s = 10\n"
         "[params]\nT = 10\nstart = [3, 14]\ngoal = [22, 25]\nlambda_per_cell = 0.0001\n")


@pytest.mark.timeout(60)
def test_ten_percent_loss_on_every_sensor_link_mission_completes_nothing_malformed(
        netns_ok, tmp_path) -> None:
    args = mission_file(tmp_path, SMALL)
    loss = LinkSpec(loss_pct=10)
    with network({"s1": loss, "s2": loss}) as (net, procs):
        # A lossy link needs a lease longer than TCP's retransmission back-off: with the
        # shipped 1 s one, three losses of one segment in a row (0.2 + 0.4 + 0.8 s) expire
        # it and drop the Sensor (seen once in a fresh-clone run)
        actor, ss = start_mission(net, tmp_path, args, 2, lease_ms=3000)
        procs += [actor, *ss]
        t0 = time.monotonic()
        actor.wait_line(lambda line: line == "DONE", timeout=50)
        took = time.monotonic() - t0
        assert actor.wait(10) == 0 and [s.wait(15) for s in ss] == [0, 0]
    s = summary(tmp_path)
    assert s["reached_goal"] and s["verdicts"]["malformed"] == 0
    assert s["runtime"]["receive_errors"] == 0 and s["verdicts"]["forged"] == 0
    assert s["verdicts"]["accepted"] > 0
    measure("loss10", mission_s=took, accepted=s["verdicts"]["accepted"], expected=22,
            stale=s["verdicts"]["stale"], deadline_misses=s["runtime"]["deadline_misses"],
            round_wait_ms_median=s["runtime"]["round_wait_ms_median"],
            membership_events=len(s["runtime"]["membership"]))


@pytest.mark.timeout(60)
def test_a_partitioned_sensor_rejoins_after_the_heal_and_contributes(netns_ok, tmp_path) -> None:
    # the default 64 x 64 map on a paced link, so the mission (~180 steps) outlasts the
    # partition however fast the encoder; stopped once the point is made
    args = mission_file(tmp_path, "[mission]\nsensors = 2\nseed = 0\nround_deadline_s = 10\n"
                                  "actor_lost_s = 60\n[params]\nT = 200\n" + PACED_LINK)
    with network({}) as (net, procs):
        actor, ss = start_mission(net, tmp_path, args, 2)
        procs += [actor, *ss]
        actor.wait_line(lambda line: round_of(line) == 2, timeout=40)
        cut = time.monotonic()
        net.partition("s2")
        dropped = actor.wait_line(lambda line: line.startswith("ROUND")
                                  and line.split()[2] == "1", timeout=15)
        detect = time.monotonic() - cut
        time.sleep(max(0.0, 10.0 - (time.monotonic() - cut)))
        net.heal("s2")
        healed = time.monotonic()
        back = actor.wait_line(lambda line: line.startswith("ROUND")
                               and line.split()[2:4] == ["2", "2"], timeout=25)
        contributed = time.monotonic() - healed
        actor.p.send_signal(signal.SIGTERM)  # end the mission early, cleanly
        assert actor.wait(20) == 3
        assert [s.wait(20) for s in ss] == [0, 0]
    s = summary(tmp_path)
    events = s["runtime"]["membership"]
    left = [e for e in events if e["sensor"] == 2 and e["event"] == "left"]
    joined = [e for e in events if e["sensor"] == 2 and e["event"] == "joined"]
    assert left and joined and joined[-1]["at"] > healed, events
    t_back = round_of(back)
    timing = json.loads((tmp_path / "actor" / "timing.json").read_text())
    after = [r for r in timing if r["t"] >= t_back and "2" in r["arrivals"]]
    assert after and s["verdicts"]["malformed"] == 0
    assert round_of(dropped) > 2
    measure("partition10", detection_upper_bound_s=detect,
            detection_s=min([left[0]["at"]] + [r["dropped"]["2"] for r in timing
                                               if "2" in r["dropped"]]) - cut,
            rejoin_after_heal_s=joined[-1]["at"] - healed,
            first_payload_after_heal_s=contributed, partition_s=healed - cut)

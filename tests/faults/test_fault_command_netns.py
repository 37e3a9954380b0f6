"""``tde launch --netns``: the faults through namespaces, iptables and tc (needs root).

Every process in its own network namespace; a partition is deploy/netns.py's
partition/heal, a drop a random iptables loss on the Sensor's link (TCP retransmits: no
payload lost), a rate change a new tbf. The namespaces are gone after the launch, also
after SIGTERM. Without namespace support the tests skip (fail under CI=true): the
``netns_ok`` fixture of tests/netns_helpers.py. Markers system, zenoh, netns.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from deploy.netns import list_namespaces
from tests import netns_helpers
from tests.netns_helpers import ROOT

pytestmark = [pytest.mark.system, pytest.mark.zenoh, pytest.mark.netns, pytest.mark.slow]

netns_ok = netns_helpers.netns_ok  # the shared fixture (pytest finds fixtures by name)


def start(tmp_path: Path, text: str, *args: str) -> subprocess.Popen:
    (tmp_path / "mission.toml").write_text(text)
    return subprocess.Popen(
        [sys.executable, "-m", "deploy.main", "launch", "--netns", "--config",
         str(tmp_path / "mission.toml"), "--json", "--out", str(tmp_path / "out"),
         "--timeout", "140", *args], cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def ours(pid: int) -> list[str]:
    """The namespaces tde launch (process ``pid``) made and left behind."""
    return [n for n in list_namespaces() if n.startswith(f"tdel-{pid}-")]


# a lossy link needs a lease longer than TCP's retransmission back-off (docs/faults.md)
MISSION = ("[mission]\nsensors = 2\nactor_lost_s = 40\nround_deadline_s = 5\n"
           "[params]\nT = 150\n[network]\nlease_ms = 3000\n")


@pytest.mark.timeout(180)
def test_partition_loss_and_rate_through_the_namespaces(netns_ok, tmp_path) -> None:
    p = start(tmp_path, MISSION, "--fault", "partition:sensor=2,round=4,duration_s=6",
              "--fault", "drop:sensor=1,round=3,percent=10,until_round=30",
              "--fault", "rate:sensor=1,round=40,rate_bps=64000,burst_bits=24000")
    out, err = p.communicate(timeout=170)
    assert p.returncode == 0, err[-3000:]
    assert ours(p.pid) == []
    s = json.loads(out.strip().splitlines()[-1])
    f = {x["kind"]: x for x in s["faults"]}
    part, drop, rate = f["partition"], f["drop"], f["rate"]
    assert part["mechanism"] == "netns partition (iptables DROP)"
    # dropped when its 3 s lease ran out, back after the heal
    assert 2000 < part["detected_after_ms"] < 6000, part
    assert part["ended_at"] - part["injected_at"] >= 6.0 and part["rejoined_round"] > 4
    # iptables loss: TCP retransmits, nothing is lost and no model drops anything
    assert drop["mechanism"] == "iptables random loss (each way)"
    assert drop["payloads_lost"] == 0 and drop["link_model"] is None
    assert drop["ended_at"] is not None and drop["ended_at"] > drop["injected_at"]
    assert rate["mechanism"] == "tc tbf" and rate["payloads_lost"] == 0
    assert s["verdicts"]["malformed"] == 0 and s["reached_goal"]
    assert s["exit_status"] == {"actor": 0, "sensor1": 0, "sensor2": 0}
    # the figures of docs/faults.md, "Measured" (run with -s to see them)
    back = [e["at"] for e in s["runtime"]["membership"]
            if e["sensor"] == 2 and e["event"] == "joined" and e["at"] > part["ended_at"]]
    rounds = s["runtime"]["rounds_communicated"]
    print(f"MEASURE partition detected_ms={part['detected_after_ms']:.0f} "
          f"rejoined_after_heal_s={back[0] - part['ended_at']:.2f} "
          f"rejoined_round={part['rejoined_round']}")
    print(f"MEASURE loss10 sensor1_accepted={s['links']['1']['accepted_messages']}/{rounds} "
          f"malformed={s['verdicts']['malformed']} stale={s['verdicts']['stale']} "
          f"deadline_misses={s['runtime']['deadline_misses']} "
          f"round_wait_ms_median={s['runtime']['round_wait_ms_median']:.0f}")


@pytest.mark.timeout(120)
def test_sigterm_ends_the_launch_and_deletes_its_namespaces(netns_ok, tmp_path) -> None:
    p = start(tmp_path, MISSION)
    assert p.stderr is not None
    for line in p.stderr:  # the first round's progress line: everything runs
        if line.startswith("launch: round"):
            break
    assert ours(p.pid), "no namespaces while the mission runs"
    p.send_signal(signal.SIGTERM)
    p.communicate(timeout=60)
    assert p.returncode != 0 and ours(p.pid) == []

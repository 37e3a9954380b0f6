"""The runtime gives exactly the in-process simulator's mission: path, cost, bits.

The rounds are one loop (:func:`actor.rounds.run_rounds`), so what is compared here is
what surrounds it: the runtime's exchange (membership, deadline, counters) and the
Sensor's process loop, over the in-memory hub for every method; the same over real Zenoh
sessions (the transport: every plan and payload through zenoh); then as real processes
over Zenoh (``tde launch``), with and without MAVLink vehicles in lockstep, against ``tde
sim`` with the same config and seed.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from actor.runtime import run_actor
from common.codebook import default_codebook
from common.codec import HEADER_BYTES, PayloadFormat
from common.methods import method
from common.mission import Mission
from common.transport.bus import InMemoryHub
from common.world import World
from sensor.runtime import SimulatedBody, run_sensor, sensor_logic
from sim.episode import run_episode

ROOT = Path(__file__).resolve().parents[2]
SAME = ("actor_path", "cost", "steps", "bits_total", "bits_per_sensor", "uplink_bytes",
        "downlink_bytes", "rejected", "sensor_starts", "reached_goal", "path_length")


def run_in_process(mission: Mission, buses=None):
    """Actor (this thread) and Sensors (threads), each on its own bus: ``buses[0]`` the
    Actor's and ``buses[i]`` Sensor i's (default: one in-memory hub)."""
    if buses is None:
        hub = InMemoryHub()
        buses = [hub.bus("actor"), *(hub.bus(f"sensor{s}") for s in mission.sensor_ids)]
    p = mission.run_params()
    world = World(mission.grid, actor_view=p.actor_view, sensor_view=p.sensor_view,
                  sensor_speed=p.sensor_speed)
    reports = {}

    def sensor(sid: int) -> None:
        logic, start = sensor_logic(mission, sid)
        bus = buses[sid]
        reports[sid] = run_sensor(mission, sid, bus, SimulatedBody(world, start), logic=logic)
        bus.close()

    threads = [threading.Thread(target=sensor, args=(s,), daemon=True) for s in mission.sensor_ids]
    for th in threads:
        th.start()
    run = run_actor(mission, buses[0], baseline=False)
    for th in threads:
        th.join(10)
    assert not any(th.is_alive() for th in threads)
    return run, reports


def reference(mission: Mission):
    starts = mission.sensor_starts()
    return run_episode(mission.grid, mission.params,
                       method(mission.method, direction=mission.direction),
                       [starts[s] for s in mission.sensor_ids])


@pytest.mark.parametrize(
    ("name", "sensors", "ell"),
    [("tde", 2, 2), ("greedy", 3, 1), ("tde-single", 1, 1), ("as", 1, 1), ("fi", 1, 1),
     ("uninformed", 0, 1)],
)
def test_in_process_runtime_equals_run_episode(name, sensors, ell) -> None:
    mission = Mission(method=name, seed=5, map_size=(32, 32)).override(
        sensors=sensors if name != "uninformed" else None, ell=ell,
        sets=("T=6", "start=[3, 14]", "goal=[22, 25]"))
    mission.check()
    run, reports = run_in_process(mission)
    ref = reference(mission).summary()
    for key in SAME:
        assert run.summary[key] == ref[key], key
    assert all(r.outcome == "done" for r in reports.values())
    assert run.summary["verdicts"]["accepted"] == len(mission.sensor_ids) * (mission.params.T + 1)


@pytest.mark.zenoh
@pytest.mark.parametrize(("name", "sensors"), [("tde", 2), ("fi", 1)])
def test_the_runtime_over_zenoh_sessions_equals_run_episode(name, sensors) -> None:
    """The same, each party on its own Zenoh session (one process, loopback ports)."""
    from tests.runtime.test_zenoh_bus import mesh

    mission = Mission(method=name, seed=5, map_size=(32, 32), round_deadline_s=30.0).override(
        sensors=sensors, ell=2, sets=("T=6", "start=[3, 14]", "goal=[22, 25]"))
    with mesh(sensors + 1) as buses:
        run, reports = run_in_process(mission, buses)
    ref = reference(mission).summary()
    for key in SAME:
        assert run.summary[key] == ref[key], key
    assert all(r.outcome == "done" for r in reports.values())
    assert run.summary["verdicts"]["accepted"] == sensors * (mission.params.T + 1)
    assert run.summary["runtime"]["deadline_misses"] == 0


def test_measured_payload_bits_equal_the_codec_formula() -> None:
    """Every byte the Sensors handed to the bus arrived; 8 x bytes = header + Eq. (bit_abstr)
    bits."""
    mission = Mission(seed=2).override(sensors=3, sets=("T=8", "lambda_per_cell=0.001"))
    run, reports = run_in_process(mission)
    s = run.summary
    fmt = PayloadFormat.from_params(mission.run_params())
    cb = default_codebook()
    formula_body = formula_payload = 0
    for sid, rep in reports.items():
        ks = [cb.template(r.theta).k for r in rep.rounds]
        assert [r.t for r in rep.rounds] == list(range(mission.params.T + 1))
        assert sum(r.body_bits for r in rep.rounds) == sum(fmt.body_bits(k) for k in ks)
        formula_body += sum(fmt.body_bits(k) for k in ks)
        formula_payload += sum(8 * HEADER_BYTES + 8 * math.ceil(fmt.body_bits(k) / 8)
                               for k in ks)
        assert s["bits_per_sensor"][str(sid)] == sum(fmt.body_bits(k) for k in ks)
    assert len({r.theta for rep in reports.values() for r in rep.rounds}) > 1  # varied sizes
    assert s["bits_total"] == formula_body
    assert s["wire"]["uplink_payload_bits"] == 8 * s["uplink_bytes"] == formula_payload


# ------------------------------------------------------------------ real processes
def tde(*args: str, timeout: float = 240) -> dict:
    out = subprocess.run([sys.executable, "-m", "deploy.main", *args], capture_output=True,
                         text=True, timeout=timeout, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout)


@pytest.fixture
def small_mission(tmp_path) -> Path:
    p = tmp_path / "mission.toml"
    p.write_text("[mission]\nround_deadline_s = 30\n[params]\nT = 4\nell = 2\n")
    return p


@pytest.mark.system
@pytest.mark.zenoh
@pytest.mark.timeout(180)
def test_launched_mission_equals_tde_sim(small_mission, tmp_path) -> None:
    sim = tde("sim", "--config", str(small_mission), "--sensors", "2", "--seed", "3", "--json")
    got = tde("launch", "--config", str(small_mission), "--sensors", "2", "--seed", "3",
              "--json", "--out", str(tmp_path / "run"))
    for key in (*SAME, "uninformed_cost", "cost_ratio", "seed", "map", "start", "goal"):
        assert got[key] == sim[key], key
    # Zenoh-level bytes are reported beside the payload bytes, and every byte sent arrived
    sent = sum(got["sensors"][s]["wire"]["payload_bytes"] for s in ("1", "2"))
    assert sent == got["uplink_bytes"] == got["wire"]["uplink_payload_bytes"]
    assert got["wire"]["uplink_zenoh_bytes"] > got["uplink_bytes"]
    assert (tmp_path / "run" / "decoded.png").exists()


@pytest.mark.system
@pytest.mark.zenoh
@pytest.mark.mavlink
@pytest.mark.timeout(240)
def test_launched_mission_with_lockstep_vehicles_equals_tde_sim(small_mission) -> None:
    sim = tde("sim", "--config", str(small_mission), "--sensors", "2", "--seed", "4", "--json")
    got = tde("launch", "--config", str(small_mission), "--sensors", "2", "--seed", "4",
              "--vehicles", "--json")
    for key in SAME:
        assert got[key] == sim[key], key
    for sid in ("1", "2"):
        assert got["sensors"][sid]["vehicle"]["moves"] == 5
        assert got["sensors"][sid]["vehicle"]["missed"] == 0

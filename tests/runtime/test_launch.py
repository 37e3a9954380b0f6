"""The runtime's protocol in process: membership, deadlines, bad input, budgets, the log filter.

The Actor and Sensor loops run as threads over the in-memory hub (fast,
deterministic). The ``system`` tests with real processes over Zenoh are in
test_launch_processes.py, their helpers in launch_helpers.py.
"""

from __future__ import annotations

import threading
import time

# re-exported: tests/faults import these from runtime.test_launch
from actor.runtime import run_actor
from common.codebook import default_codebook
from common.codec import PayloadFormat, SensorMessage, encode_message
from common.methods import method
from common.mission import LinkConfig, Mission
from common.transport.bus import InMemoryHub
from common.world import World
from sensor.runtime import SimulatedBody, run_sensor, sensor_logic
from sim.episode import run_episode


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


def test_a_sensor_without_an_actor_diagnoses_once_and_keeps_the_finding(caplog) -> None:
    """``diagnose`` (tde sensor: the TLS probe) runs once, after half the join timeout here,
    in the background; its lines are logged and land in the report even when the Sensor
    gives up before the probe is done. A diagnosis that fails stops nothing."""
    import logging

    from sensor.runtime import diagnose_after_s

    m = Mission(join_timeout_s=0.4, actor_lost_s=0.3).override(sensors=1)
    assert diagnose_after_s(m) == 0.2 and diagnose_after_s(Mission()) == 5.0
    p = m.run_params()
    world = World(m.grid, actor_view=p.actor_view, sensor_view=p.sensor_view)
    logic, start = sensor_logic(m, 1)
    calls: list[float] = []
    t0 = time.monotonic()

    def slow() -> list[str]:
        calls.append(time.monotonic() - t0)
        time.sleep(0.5)  # still probing when the join timeout ends the wait
        return ["tls/10.0.0.1:7447: why"]

    with caplog.at_level(logging.WARNING, logger="tde.sensor"):
        report = run_sensor(m, 1, InMemoryHub().bus("s1"), SimulatedBody(world, start),
                            logic=logic, diagnose=slow)
    assert report.outcome == "actor_lost" and report.diagnosis == ["tls/10.0.0.1:7447: why"]
    assert len(calls) == 1 and calls[0] >= 0.2
    assert "no Actor yet; tls/10.0.0.1:7447: why" in caplog.text

    def broken() -> list[str]:
        raise RuntimeError("probe bug")

    logic, start = sensor_logic(m, 1)
    report = run_sensor(m, 1, InMemoryHub().bus("s1"), SimulatedBody(world, start),
                        logic=logic, diagnose=broken)
    assert report.outcome == "actor_lost" and report.diagnosis == []
    assert "link diagnosis failed: probe bug" in caplog.text


def test_a_diagnosis_that_ends_after_the_actor_came_is_dropped() -> None:
    """Sensors started before the Actor: the probe began while no Actor was there, but its
    line arrives once the Actor's token is up; it describes a wait that is over."""
    m = Mission(join_timeout_s=0.4, actor_lost_s=0.3).override(sensors=1)
    p = m.run_params()
    world = World(m.grid, actor_view=p.actor_view, sensor_view=p.sensor_view)
    logic, start = sensor_logic(m, 1)
    hub = InMemoryHub()
    fake_actor = hub.bus("actor")

    def late():
        fake_actor.declare_token("l/a")  # the Actor comes up while the probe runs
        time.sleep(0.3)
        yield "tls/10.0.0.1:7447: cannot reach 10.0.0.1:7447 over TCP: refused"

    # the Actor vanishes later, so that the Sensor ends (actor_lost)
    gone = threading.Timer(1.0, fake_actor.close)
    gone.start()
    try:
        report = run_sensor(m, 1, hub.bus("s1"), SimulatedBody(world, start), logic=logic,
                            diagnose=late)
    finally:
        gone.cancel()
    assert report.outcome == "actor_lost" and report.diagnosis == []


def test_a_flood_of_bad_payloads_does_not_flood_the_log() -> None:
    import logging

    from common.cli.lifecycle import RateLimit

    f = RateLimit(first=3, every=100)
    recs = [logging.LogRecord("actor.node", logging.WARNING, __file__, 1, "bad %r", ("x",), None)
            for _ in range(1000)]
    passed = [i for i, r in enumerate(recs) if f.filter(r)]
    assert passed == [0, 1, 2, 3, *range(99, 1000, 100)]
    assert "further ones" in recs[3].msg
    other = logging.LogRecord("actor.node", logging.WARNING, __file__, 1, "other", (), None)
    assert f.filter(other)  # counted per message template


def test_a_sensor_lost_and_back_within_one_round_is_seen_to_leave_and_join() -> None:
    """A kill and a restart can both land while the Actor waits for one round's payloads:
    the token vanishes mid-round and is back at the next round's start. The Actor's
    liveliness view is scripted here (one look without Sensor 2, mid-round 7)."""
    from common.transport.bus import ForwardingBus

    class Blink(ForwardingBus):
        def __init__(self, inner) -> None:
            super().__init__(inner)
            self.script: list[bool] = []  # per alive() call from now on: hide Sensor 2?

        def alive(self, key_expr: str) -> set[str]:
            keys = self.inner.alive(key_expr)
            if self.script and self.script.pop(0):
                keys = {k for k in keys if not k.endswith("/2")}
            return keys

    m = Mission(seed=1, round_deadline_s=30.0).override(sensors=2, sets=("T=12",))
    hub = InMemoryHub()
    reports: dict = {}
    threads = [start_sensor(hub, m, s, reports) for s in m.sensor_ids]
    bus = Blink(hub.bus("actor"))

    def progress(info: dict) -> None:
        if info["t"] == 6:
            bus.script = [False, True]  # round 7's start sees it; its first poll does not

    run = run_actor(m, bus, baseline=False, progress=progress)
    for th in threads:
        th.join(10)
    s = run.summary
    events = [(e["sensor"], e["event"], e["t"]) for e in s["runtime"]["membership"]]
    assert events == [(2, "left", 7), (2, "joined", 8)]
    assert s["reached_goal"] and s["runtime"]["deadline_misses"] == 0

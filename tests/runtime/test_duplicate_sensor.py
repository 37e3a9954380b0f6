"""A second Sensor with an id already alive is refused and never changes the result.

In process over the in-memory hub (the real processes over Zenoh are at the end, a
``system`` test). Two ways in: the id's token is in the newcomer's own view (refused
before it declares anything), or it is not (a Sensor that dials only the Actor does not
see the other Sensors' tokens): then the Actor refuses its instance token.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest

from actor.runtime import run_actor
from common.transport.bus import ForwardingBus, InMemoryHub
from common.transport.id_claims import (
    SENSOR_TOKENS_EXPR,
    ClaimWatch,
    SensorIdTakenError,
    claim_id,
)
from common.world import World
from sensor.runtime import SimulatedBody, run_sensor, sensor_logic
from tests.runtime.test_launch import in_process, small, start_sensor


class Blind(ForwardingBus):
    """A Sensor's bus that sees no other Sensor's token (a Zenoh peer dialling the Actor);
    a token another bus holds already stays that bus's (Zenoh merges them: the key lives
    until both left, where the hub would hand it to the last one declaring it)."""

    def declare_token(self, key: str) -> None:
        if not self.inner.alive(key):
            self.inner.declare_token(key)

    def alive(self, key_expr: str) -> set[str]:
        return {k for k in self.inner.alive(key_expr) if not k.startswith("l/s/")}


def test_a_second_sensor_seeing_the_id_alive_refuses_before_declaring() -> None:
    hub = InMemoryHub()
    first = hub.bus("first")
    claim_id(first, 2)
    second = hub.bus("second")
    with pytest.raises(SensorIdTakenError, match="--id 2: another Sensor holds Sensor id 2"):
        claim_id(second, 2)
    assert len(hub.bus("look").alive("l/s/2/*")) == 1  # nothing of the second was declared


def test_a_refused_instance_takes_over_once_the_holder_is_gone() -> None:
    hub = InMemoryHub()
    actor = hub.bus("actor")
    watch = ClaimWatch(actor)
    old, new = Blind(hub.bus("old")), Blind(hub.bus("new"))
    claim_id(old, 3)
    watch.check(actor.alive(SENSOR_TOKENS_EXPR))
    claim = claim_id(new, 3, grace_s=10.0)
    assert watch.check(actor.alive(SENSOR_TOKENS_EXPR)) == [3]
    assert not claim.holds(0.0) and not claim.holds(5.0)  # refused: answers no plan
    old.close()  # a restart within the lease of the one before
    assert watch.check(actor.alive(SENSOR_TOKENS_EXPR)) == []
    assert claim.holds(6.0)
    late = claim_id(Blind(hub.bus("late")), 3, grace_s=1.0)
    assert watch.check(actor.alive(SENSOR_TOKENS_EXPR)) == [3]
    assert not late.holds(0.0)
    with pytest.raises(SensorIdTakenError):
        late.holds(1.5)


def impostor(hub: InMemoryHub, mission, out: dict) -> threading.Thread:
    p = mission.run_params()
    world = World(mission.grid, actor_view=p.actor_view, sensor_view=p.sensor_view)

    def body() -> None:
        logic, _ = sensor_logic(mission, 2)
        bus = Blind(hub.bus("impostor"))
        try:  # elsewhere on the map than the real Sensor 2: its payloads would differ
            run_sensor(mission, 2, bus, SimulatedBody(world, (20, 20)), logic=logic)
            out["error"] = None
        except SensorIdTakenError as e:
            out["error"] = e
        bus.close()

    th = threading.Thread(target=body, daemon=True)
    th.start()
    return th


def test_the_actor_refuses_a_second_instance_and_the_result_does_not_change(
        monkeypatch) -> None:
    monkeypatch.setattr("sensor.runtime.claim_grace_s", lambda mission: 0.2)
    m = small().override(sets=("T=20",))
    alone, _ = in_process(m)
    hub = InMemoryHub()
    reports: dict = {}
    threads = [start_sensor(hub, m, s, reports) for s in m.sensor_ids]
    out: dict = {}
    look = hub.bus("look")

    def progress(info: dict) -> None:
        if info["t"] == 2:
            threads.append(impostor(hub, m, out))
            deadline = time.monotonic() + 5
            while len(look.alive("l/s/2/*")) < 2 and time.monotonic() < deadline:
                time.sleep(0.005)

    run = run_actor(m, hub.bus("actor"), baseline=False, progress=progress)
    for th in threads:
        th.join(10)
    assert isinstance(out["error"], SensorIdTakenError)
    events = [(e["sensor"], e["event"]) for e in run.summary["runtime"]["membership"]]
    assert events == [(2, "duplicate_sensor")]
    for key in ("cost", "steps", "actor_path", "bits_per_sensor", "rejected"):
        assert run.summary[key] == alone.summary[key], key
    assert run.summary["verdicts"] == alone.summary["verdicts"]


@pytest.mark.system
@pytest.mark.zenoh
@pytest.mark.timeout(150)
def test_two_tde_sensor_id_2_processes_the_second_exits_2_result_unchanged(tmp_path) -> None:
    from common.methods import method
    from common.mission import load_mission
    from sim.episode import run_episode
    from tests.runtime.launch_helpers import (
        PACED_LINK,
        cleanup,
        mission_file,
        round_of,
        start_actor,
        start_sensor_proc,
    )

    args = mission_file(tmp_path, "[mission]\nsensors = 2\nseed = 1\nround_deadline_s = 30\n"
                                  "[params]\nT = 30\n" + PACED_LINK)
    with cleanup() as procs:
        actor, port = start_actor(procs, tmp_path, args)
        s1 = start_sensor_proc(procs, tmp_path, args, 1, port)
        s2 = start_sensor_proc(procs, tmp_path, args, 2, port)
        actor.wait_line(lambda line: round_of(line) == 2)
        twin = start_sensor_proc(procs, tmp_path, args, 2, port, tag="twin")
        assert twin.wait(60) == 2
        actor.wait_line(lambda line: line == "DONE", timeout=120)
        assert actor.wait() == 0 and s1.wait() == 0 and s2.wait() == 0
    err = (tmp_path / "sensor2twin.log").read_text()
    assert "--id 2: another Sensor holds Sensor id 2" in err, err[-2000:]
    s = json.loads((tmp_path / "actor" / "summary.json").read_text())
    assert [(e["sensor"], e["event"]) for e in s["runtime"]["membership"]] == [
        (2, "duplicate_sensor")]
    mission = load_mission(Path(args[args.index("--config") + 1]))
    starts = mission.sensor_starts()
    ref = run_episode(mission.grid, mission.params, method(mission.method),
                      [starts[sid] for sid in mission.sensor_ids])
    assert s["actor_path"] == [list(c) for c in ref.actor_path]
    assert s["cost"] == ref.cost and s["bits_total"] == ref.bits_total

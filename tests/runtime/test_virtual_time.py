"""The runtime's deadlines, membership and "Actor lost" at their real settings, in virtual time.

The Actor's and the Sensor's process loops (:func:`actor.runtime.run_actor`,
:func:`sensor.runtime.run_sensor`) run on a :class:`~common.transport.clock.VirtualClock`
over the in-memory hub, single-threaded: the Sensors are their node logic
(:class:`sensor.node.SensorNode`), polled whenever the Actor would wait, so time jumps only
when nothing else can happen. A 5 s deadline or a 60 s join timeout passes at once, and
every time the loops measure is exact, not "within a margin of the machine's load".
"""

from __future__ import annotations

import math

import pytest

from actor.runtime import run_actor
from common.messages import ACTOR_PRESENCE_KEY, sensor_presence_key
from common.mission import Mission
from common.transport.bus import InMemoryHub
from common.transport.clock import SystemClock, VirtualClock
from common.world import World
from sensor.node import SensorNode
from sensor.runtime import SimulatedBody, run_sensor, sensor_logic


class Fleet:
    """Sensors as node logic on the hub, polled by the clock's ``idle``: each handles
    every plan waiting, and one that got the done plan leaves (its token goes)."""

    def __init__(self, hub: InMemoryHub, mission: Mission) -> None:
        self.hub, self.mission = hub, mission
        p = mission.run_params()
        self.world = World(mission.grid, actor_view=p.actor_view, sensor_view=p.sensor_view)
        self.nodes: dict[int, SensorNode] = {}

    def start(self, sid: int) -> None:
        logic, start = sensor_logic(self.mission, sid)
        bus = self.hub.bus(f"sensor{sid}")
        self.nodes[sid] = SensorNode(logic, bus, SimulatedBody(self.world, start))
        bus.declare_token(sensor_presence_key(sid))

    def kill(self, sid: int) -> None:
        self.nodes.pop(sid).bus.close()

    def idle(self) -> None:
        for sid, node in list(self.nodes.items()):
            node.poll()
            if node.done:
                self.kill(sid)


def test_the_virtual_clock_jumps_only_when_waiting_and_stops_at_each_event() -> None:
    hub = InMemoryHub()
    inbox = hub.bus("a").subscribe("x", capacity=4)
    sender = hub.bus("b")
    seen: list[float] = []
    clock = VirtualClock(start=10.0, idle=lambda: seen.append(clock.now()))
    clock.at(12.5, lambda: sender.publish("x", b"late"))
    sender.publish("x", b"now")
    assert clock.receive(inbox, 5.0).payload == b"now" and clock.now() == 10.0 and seen == []
    assert clock.receive(inbox, 1.0) is None and clock.now() == 11.0 and seen == [10.0]
    assert clock.receive(inbox, 5.0) is None and clock.now() == 16.0  # the event ran at 12.5
    assert clock.receive(inbox, 0.0).payload == b"late"
    clock.sleep(2.0)
    assert clock.now() == 18.0 and seen == [10.0, 11.0, 16.0]
    wall = SystemClock()
    assert wall.receive(inbox, 0.0) is None and wall.now() > 0


def test_a_silent_sensor_costs_each_round_exactly_the_default_deadline() -> None:
    """Sensor 2 is present (its token is up) but never answers: every round of t <= T
    waits the whole ``round_deadline_s`` (the default, 5 s), Sensor 1's payloads are all
    used, and at the end the Actor waits one more deadline for Sensor 2 to leave."""
    m = Mission(seed=1, map_size=(32, 32)).override(
        sensors=2, sets=("T=3", "start=[3, 14]", "goal=[22, 25]"))
    assert m.round_deadline_s == 5.0
    hub = InMemoryHub()
    fleet = Fleet(hub, m)
    fleet.start(1)
    hub.bus("sensor2").declare_token(sensor_presence_key(2))
    clock = VirtualClock(start=100.0, idle=fleet.idle)
    run = run_actor(m, hub.bus("actor"), baseline=False, clock=clock)
    s = run.summary
    assert [r.t for r in run.timing] == [0, 1, 2, 3]
    assert all(r.deadline_hit and math.isclose(r.wait_s, 5.0) for r in run.timing)
    assert all(r.arrivals == {1: 0.0} for r in run.timing)  # no time passes for Sensor 1
    assert s["runtime"]["deadline_misses"] == 4 and s["links"]["1"]["accepted_messages"] == 4
    assert s["links"]["2"]["accepted_messages"] == 0 and s["reached_goal"]
    assert math.isclose(s["runtime"]["communication_s"], 4 * 5.0)  # first plan to last wait
    assert clock.now() == pytest.approx(100.0 + 4 * 5.0 + 5.0, abs=0.01)


def test_a_sensor_that_leaves_is_dropped_and_one_that_joins_is_taken_in() -> None:
    """Sensor 2 leaves after round 4 and comes back (a fresh process) after round 12: it is
    seen to leave before round 5 and taken in at round 13, exactly; no deadline passes."""
    m = Mission(seed=1, round_deadline_s=30.0).override(sensors=2, sets=("T=30",))
    hub = InMemoryHub()
    fleet = Fleet(hub, m)
    for sid in m.sensor_ids:
        fleet.start(sid)
    events: list[dict] = []

    def progress(info: dict) -> None:
        events.append(info)
        if info["t"] == 4:
            fleet.kill(2)
        if info["t"] == 12:
            fleet.start(2)

    clock = VirtualClock(idle=fleet.idle)
    s = run_actor(m, hub.bus("actor"), baseline=False, progress=progress, clock=clock).summary
    membership = [(e["event"], e["sensor"], e["t"]) for e in s["runtime"]["membership"]]
    assert membership == [("left", 2, 5), ("joined", 2, 13)]
    assert s["links"]["1"]["accepted_messages"] == 31
    assert s["links"]["2"]["accepted_messages"] == 5 + (31 - 13)
    # no time passed but the one 5 ms look, at the end, for the Sensors to have left
    assert s["runtime"]["deadline_misses"] == 0 and clock.now() == 0.005
    assert [e["active"] for e in events[:31]] == [2] * 5 + [1] * 8 + [2] * 18


def test_a_sensor_killed_mid_round_ends_the_wait_when_its_token_goes() -> None:
    """Sensor 2 stops answering in round 2 and its token expires 1.5 s later: the Actor
    stops waiting then (not at the 30 s deadline) and goes on with Sensor 1 alone."""
    m = Mission(seed=1, round_deadline_s=30.0).override(sensors=2, sets=("T=6",))
    hub = InMemoryHub()
    fleet = Fleet(hub, m)
    for sid in m.sensor_ids:
        fleet.start(sid)
    clock = VirtualClock(start=50.0, idle=fleet.idle)
    silent = fleet.nodes[2]

    def progress(info: dict) -> None:
        if info["t"] == 1:  # from round 2 on, Sensor 2 hangs; its lease runs out at 51.5
            fleet.nodes.pop(2)
            clock.at(51.5, silent.bus.close)

    run = run_actor(m, hub.bus("actor"), baseline=False, progress=progress, clock=clock)
    r2 = run.timing[2]
    assert r2.active == [1, 2] and r2.arrivals == {1: 0.0} and not r2.deadline_hit
    assert r2.dropped == {2: pytest.approx(51.5, abs=0.021)}
    assert r2.wait_s == pytest.approx(1.5, abs=0.021)
    assert [r.active for r in run.timing[3:]] == [[1]] * 4
    left = [e for e in run.summary["runtime"]["membership"] if e["event"] == "left"]
    assert [(e["sensor"], e["t"], e["at"]) for e in left] == [(2, 2, r2.dropped[2])]


def test_a_sensor_gives_up_after_the_default_join_timeout_and_actor_lost() -> None:
    """No Actor: the Sensor gives up after ``join_timeout_s`` (default 60 s). An Actor
    present for 100 s, then gone without a done plan: it gives up ``actor_lost_s``
    (default 10 s) later. Measured in the Sensor's own clock, to one poll (0.05 s)."""
    m = Mission().override(sensors=1)
    assert (m.join_timeout_s, m.actor_lost_s) == (60.0, 10.0)
    p = m.run_params()
    world = World(m.grid, actor_view=p.actor_view, sensor_view=p.sensor_view)
    hub = InMemoryHub()

    def serve(clock: VirtualClock) -> str:
        logic, start = sensor_logic(m, 1)
        bus = hub.bus("sensor1")
        report = run_sensor(m, 1, bus, SimulatedBody(world, start), logic=logic, clock=clock)
        bus.close()
        return report.outcome

    clock = VirtualClock()
    assert serve(clock) == "actor_lost" and 60.0 < clock.now() <= 60.0 + 0.051
    actor = hub.bus("actor")
    actor.declare_token(ACTOR_PRESENCE_KEY)
    clock = VirtualClock()
    clock.at(100.0, actor.close)
    assert serve(clock) == "actor_lost" and 110.0 < clock.now() <= 110.0 + 0.101

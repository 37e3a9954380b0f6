"""The Actor's view messages (actor/view_publisher.py) over the in-memory hub: one per
round, then the end; what they say agrees with the summary; they change nothing of it."""

from __future__ import annotations

import logging
import threading

import pytest

import actor.view_publisher as view_publisher
from actor.runtime import run_actor
from common.messages import PLAN_KEY, PlanMessage
from common.mission import Mission
from common.transport.bus import Bus, ForwardingBus, InMemoryHub
from common.view_messages import VIEW_KEY, EndView, RoundView, ViewEvent, decode_view
from common.world import World
from sensor.runtime import SimulatedBody, run_sensor, sensor_logic

#: what a run with and without views must share: everything but the wall times
WALL = ("communication_s", "round_wait_ms_median")


def small() -> Mission:
    m = Mission(seed=5, map_size=(32, 32)).override(
        sensors=2, ell=2, sets=("T=6", "start=[3, 14]", "goal=[22, 25]"))
    m.check()
    return m


def run(mission: Mission, *, view: bool = True, wrap=None, stop_sensor_at=None,
        garbage_at=None):
    """The mission with Sensors as threads; the Actor's run and the views a watcher got.
    ``stop_sensor_at=(sid, t)`` stops that Sensor once the plan of round t is out;
    ``garbage_at=t`` publishes 5 bytes on ``s/1`` then."""
    hub = InMemoryHub()
    watch = hub.bus("watcher").subscribe(VIEW_KEY, capacity=100_000)
    p = mission.run_params()
    world = World(mission.grid, actor_view=p.actor_view, sensor_view=p.sensor_view,
                  sensor_speed=p.sensor_speed)
    stops = {s: threading.Event() for s in mission.sensor_ids}
    spy = hub.bus("spy")

    def on_publish(sender: str, key: str, payload: bytes) -> bool:
        if key == PLAN_KEY and sender == "actor":
            t = PlanMessage.decode(payload).t
            if stop_sensor_at is not None and t >= stop_sensor_at[1]:
                stops[stop_sensor_at[0]].set()
            if garbage_at is not None and t == garbage_at:
                threading.Thread(target=spy.publish, args=("s/1", b"\x01junk")).start()
        return True

    hub.hooks.append(on_publish)

    def sensor(sid: int) -> None:
        logic, start = sensor_logic(mission, sid)
        bus = hub.bus(f"sensor{sid}")
        run_sensor(mission, sid, bus, SimulatedBody(world, start), logic=logic,
                   stop=stops[sid])
        bus.close()

    threads = [threading.Thread(target=sensor, args=(s,), daemon=True)
               for s in mission.sensor_ids]
    for th in threads:
        th.start()
    bus: Bus = hub.bus("actor")
    out = run_actor(mission, wrap(bus) if wrap else bus, baseline=False, view=view)
    for th in threads:
        th.join(10)
    return out, [decode_view(m.payload) for m in watch.drain()]


def same_summary(a: dict, b: dict) -> None:
    a, b = dict(a), dict(b)
    ra, rb = dict(a.pop("runtime")), dict(b.pop("runtime"))
    for key in WALL:
        ra.pop(key), rb.pop(key)
    for r in (ra, rb):
        r["membership"] = [{k: v for k, v in e.items() if k != "at"} for e in r["membership"]]
    assert a == b and ra == rb


def test_one_view_per_round_then_the_end_agreeing_with_the_summary() -> None:
    mission = small()
    out, views = run(mission)
    s = out.summary
    rounds, end = views[:-1], views[-1]
    assert all(isinstance(v, RoundView) for v in rounds) and isinstance(end, EndView)
    assert [v.t for v in rounds] == list(range(s["steps"]))
    assert (end.steps, end.cost, end.bits_total, end.reached_goal, end.interrupted) == (
        s["steps"], s["cost"], s["bits_total"], s["reached_goal"], False)
    last = rounds[-1]
    assert [list(c) for c in last.route] == s["actor_path"] and last.actor == tuple(
        s["goal"])
    for sid in mission.sensor_ids:  # the per-round bits add up to the summary's links
        link = s["links"][str(sid)]
        assert sum(v.bits_received.get(sid, 0) for v in rounds) == link["received_bits"]
        assert sum(v.bits_accepted.get(sid, 0) for v in rounds) == link["accepted_bits"]
        assert len(last.trails[sid]) == link["accepted_messages"]
    comm = [v for v in rounds if v.active]
    assert [v.t for v in comm] == [r.t for r in out.timing]
    assert [v.wait_s for v in comm] == [r.wait_s for r in out.timing]
    assert all(v.maps is None or v.maps.shape == (32, 32) for v in rounds)
    assert rounds[0].maps is not None and rounds[-1].maps is not None
    assert end.maps is not None
    xhat, _h, seen = end.maps.arrays()
    truth = mission.grid.values
    known = ~(seen != seen)  # not NaN: what the Actor saw itself, exactly as it is
    assert known.sum() > 0 and abs(seen[known] - truth[known]).max() <= 0.5 / 254 + 1e-12
    assert abs(xhat[known] - truth[known]).max() <= 0.5 / 255 + 1e-9


def test_views_change_nothing_of_the_summary_or_the_timing_rows() -> None:
    with_view, views = run(small())
    without, none = run(small(), view=False)
    assert none == [] and len(views) == with_view.summary["steps"] + 1
    same_summary(with_view.summary, without.summary)
    assert [(r.t, r.active, sorted(r.arrivals)) for r in with_view.timing] == [
        (r.t, r.active, sorted(r.arrivals)) for r in without.timing]


def test_maps_only_at_round_zero_and_the_last_when_the_wall_clock_says_not_yet(
        monkeypatch) -> None:
    monkeypatch.setattr(view_publisher, "MAPS_EVERY_S", 1e9)
    _, views = run(small())
    rounds = views[:-1]
    assert [v.t for v in rounds if v.maps is not None] == [0, rounds[-1].t]
    monkeypatch.setattr(view_publisher, "MAPS_EVERY_S", 0.0)
    _, views = run(small())
    assert all(v.maps is not None for v in views)


def test_membership_and_verdict_events_are_those_of_the_summary() -> None:
    out, views = run(small(), stop_sensor_at=(2, 2), garbage_at=1)
    rt = out.summary["runtime"]
    events = [(v.t, e) for v in views[:-1] for e in v.events]
    membership = [(e["event"], e["sensor"]) for e in rt["membership"]]
    assert views[0].events[:2] == (ViewEvent("started", 1), ViewEvent("started", 2))
    assert ("left", 2) in membership
    assert [(e.event, e.sensor) for _, e in events
            if e.event in ("joined", "left", "duplicate_sensor")] == membership
    assert sum(e.count for _, e in events if e.event == "malformed") == \
        out.summary["verdicts"]["malformed"] == 1
    last = [v for v in views[:-1] if v.active][-1]  # round T: Sensor 2 long gone
    assert last.t == 6 and last.active == (1,) and last.bits_accepted.get(2, 0) == 0


class FailingView(ForwardingBus):
    def publish(self, key: str, payload: bytes) -> None:
        if key == VIEW_KEY:
            raise RuntimeError("no route for v")
        super().publish(key, payload)


def test_a_view_that_cannot_be_published_is_logged_once_and_changes_nothing(caplog) -> None:
    with caplog.at_level(logging.WARNING, logger="tde.actor"):
        failing, views = run(small(), wrap=FailingView)
    assert views == []
    assert [r.message for r in caplog.records if "view" in r.message] == [
        "actor: view: could not publish on 'v': no route for v (further failures are not "
        "logged)"]
    plain, _ = run(small(), view=False)
    same_summary(failing.summary, plain.summary)


@pytest.mark.parametrize("enabled", [True, False])
def test_for_runtime_gives_the_hooks_either_way(enabled) -> None:
    pub = view_publisher.ViewPublisher.for_runtime(type("RT", (), {
        "ids": [], "mission": small()})(), enabled)
    assert isinstance(pub, view_publisher.ViewPublisher) is enabled
    assert callable(pub.planned) and callable(pub.closed) and callable(pub.ended)

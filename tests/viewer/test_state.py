"""The viewer's state (sim/viewer/state.py) fed a hand-made sequence of messages: what its
JSON says (trails, bits per round per link, events newest first, the end), malformed
messages counted and never raised, a new mission and a restarted Actor."""

from __future__ import annotations

import base64
import json

import numpy as np

from common.codebook import default_codebook
from common.codec import PayloadFormat, SensorMessage, encode_message
from common.messages import PlanMessage
from common.params import Params
from common.view_messages import (
    EndView,
    LinkView,
    MapView,
    RoundView,
    ViewEvent,
    encode_view,
)
from sim.viewer.state import ViewerState

SHAPE = (3, 4)


def rv(t: int, **kw) -> bytes:
    base = dict(t=t, horizon=1, max_steps=50, shape=SHAPE, start=(0, 0), goal=(2, 3),
                actor=(0, t), plan=((0, t), (1, t)), route=tuple((0, i) for i in range(t + 1)),
                sensors={1: (2, 2)}, trails={1: ((2, 2),)}, active=(1,), accepted=(1,),
                bits_received={1: 0}, bits_accepted={1: 0},
                links={1: LinkView(bits_per_round=400)}, events=(), verdicts={"accepted": 1},
                plan_s=0.002, wait_s=0.05, close_s=0.001, deadline_hit=False, maps=None)
    return encode_view(RoundView(**{**base, **kw}))


def payload(sid: int, t: int) -> bytes:
    p = Params()
    return encode_message(SensorMessage(sensor_id=sid, t=t, position=(10, 10), theta=10,
                                        mean=np.array([0.5]), variance=np.array([0.0])),
                          default_codebook(), PayloadFormat.from_params(p))


def maps_of(level: float) -> MapView:
    xhat = np.full(SHAPE, level)
    exact = np.full(SHAPE, np.nan)
    exact[0, 0] = 0.0
    return MapView.from_arrays(xhat, np.ones(SHAPE), exact)


def names(snap: dict) -> list[str]:
    return [e["event"] for e in snap["events"]]


def test_a_hand_made_mission_as_the_page_sees_it() -> None:
    truth = np.arange(12).reshape(SHAPE) / 11
    st = ViewerState(truth, now=lambda: 7.0)
    assert st.snapshot()["status"]["phase"] == "waiting"
    st.on_presence({"l/a"})
    st.on_message("v", rv(0, bits_received={1: 120}, bits_accepted={1: 120},
                          events=(ViewEvent("started", 1),), maps=maps_of(0.5)))
    one = payload(1, 0)
    st.on_message("s/1", one)  # the viewer's own count: 8 x the bytes, under round 0
    st.on_message("p", PlanMessage(t=1, path=((0, 1), (0, 2)), actions={1: 2}).encode())
    snap = st.snapshot()
    assert snap["plan"] == [[0, 1], [0, 2]]  # the plan of round 1 is newer than round 0's
    st.on_message("v", rv(1, trails={1: ((2, 2), (2, 3))}, sensors={1: (2, 3)},
                          accepted=(), bits_received={1: 64}, deadline_hit=True,
                          events=(ViewEvent("late", 1), ViewEvent("stale", None, 2))))
    st.on_message("v", rv(2, active=(), accepted=(), trails={1: ((2, 2), (2, 3))},
                          sensors={1: (2, 3)}))
    st.on_message("v", encode_view(EndView(steps=3, cost=4.5, bits_total=184,
                                           reached_goal=True, interrupted=False,
                                           maps=maps_of(0.25))))
    snap = st.snapshot()
    json.dumps(snap, allow_nan=False)
    assert snap["status"]["phase"] == "ended" and snap["status"]["t"] == 2
    assert snap["status"]["end"] == {"steps": 3, "cost": 4.5, "bits_total": 184,
                                     "reached_goal": True, "interrupted": False}
    assert snap["sensors"] == [{"id": 1, "position": [2, 3], "trail": [[2, 2], [2, 3]],
                                "active": False, "accepted": False, "present": None}]
    assert snap["route"] == [[0, 0], [0, 1], [0, 2]] and snap["plan"] == [[0, 2], [1, 2]]
    # round 2: Sensor 1 not active and nothing received, so not a round of its link
    assert snap["links"] == [{"id": 1, "bits_per_round": 400, "rate_bps": None,
                              "rounds": [[0, 120, 120, 8 * len(one)], [1, 64, 0, None]],
                              "seen": [[0, 8 * len(one)]]}]
    assert names(snap) == ["mission_ended", "stale", "late", "started", "token_appeared"]
    assert snap["events"][1]["count"] == 2 and snap["events"][2]["sensor"] == 1
    assert snap["timing"][1] == [1, 2.0, 50.0, 1.0, True]
    maps = st.maps()
    assert maps["t"] == 3 and maps["truth_source"] == "mission" and maps["version"] == 2
    assert maps["final"] is True
    truth_bytes = base64.b64decode(maps["truth"])
    assert list(truth_bytes) == [round(254 * v / 11) for v in range(12)]
    assert set(base64.b64decode(maps["xhat"])) == {64}  # round(255 * 0.25)


def test_malformed_messages_are_counted_and_shown_never_raised() -> None:
    st = ViewerState()
    st.on_message("v", b"junk")
    st.on_message("v", rv(0, actor=(9, 9)))  # off the 3 x 4 map
    st.on_message("p", b"\x00")
    st.on_message("s/2", b"abc")  # shorter than a header
    st.on_message("s/2", payload(1, 0))  # a header naming Sensor 1 on Sensor 2's key
    snap = st.snapshot()
    assert snap["status"]["malformed"] == {"v": 2, "p": 1, "s": 2}
    assert names(snap) == ["malformed_s", "malformed_s", "malformed_p", "malformed_v",
                           "malformed_v"]
    assert "actor" in snap["events"][3]["text"]
    assert snap["status"]["phase"] == "waiting" and snap["status"]["messages"] == 5


def test_a_new_mission_after_the_end_and_a_restarted_actor() -> None:
    st = ViewerState()
    for t in range(3):
        st.on_message("v", rv(t))
    st.on_message("v", rv(1))  # an Actor that came back replays from an earlier round
    assert names(st.snapshot())[0] == "actor_restarted"
    st.on_message("v", encode_view(EndView(3, 1.0, 0, True, False)))
    st.on_message("v", rv(0))
    snap = st.snapshot()
    assert names(snap)[0] == "new_mission" and snap["status"]["phase"] == "running"
    assert [row[0] for row in snap["timing"]] == [0]


def test_presence_tokens_say_who_is_here() -> None:
    st = ViewerState()
    st.on_presence({"l/a", "l/s/1", "l/s/1/abc123"})  # the instance token is not shown
    st.on_message("v", rv(0))
    st.on_presence({"l/a"})
    snap = st.snapshot()
    assert [(e["event"], e["key"], e["sensor"]) for e in snap["events"]] == [
        ("token_gone", "l/s/1", 1), ("token_appeared", "l/s/1", 1),
        ("token_appeared", "l/a", None)]
    assert snap["status"]["actor_present"] is True
    assert snap["sensors"][0]["present"] is None  # no Sensor token in view: unknown


def test_truth_of_another_shape_falls_back_to_what_the_actor_saw() -> None:
    st = ViewerState(np.zeros((5, 5)))
    st.on_message("v", rv(0, maps=maps_of(0.5)))
    maps = st.maps()
    assert maps["truth_source"] == "actor"
    assert list(base64.b64decode(maps["truth"])) == [0] + [255] * 11

"""ActorLogic's verdicts on uplink payloads, and its bookkeeping of Sensor positions."""

from __future__ import annotations

import numpy as np

from actor.node import ActorLogic, Verdict
from common.codebook import default_codebook
from common.codec import PayloadFormat, SensorMessage, encode_message
from common.params import Params

P = Params(start=(2, 2), goal=(17, 17), T=5)
CB = default_codebook()
FMT = PayloadFormat.from_params(P)


def payload(sid: int, t: int, pos=(5, 5), theta: int = 10) -> bytes:
    k = CB.template(theta).k
    msg = SensorMessage(sensor_id=sid, t=t, position=pos, theta=theta,
                        mean=np.full(k, 0.25), variance=np.full(k, 0.01))
    return encode_message(msg, CB, FMT)


def actor() -> ActorLogic:
    a = ActorLogic(params=P, codebook=CB, fmt=FMT, map_shape=(20, 20), selection="mdp",
                   sensor_starts={1: (5, 5)})
    a.plan(0, [1])
    return a


def test_verdicts() -> None:
    a = actor()
    assert a.receive("s/1", b"\x00garbage") is Verdict.MALFORMED
    assert a.receive("s/1", payload(2, 0)) is Verdict.FORGED  # header id != key
    assert a.receive("s/2", payload(2, 0)) is Verdict.FORGED  # not a mission Sensor
    assert a.receive("x/1", payload(1, 0)) is Verdict.FORGED  # not a Sensor key
    assert a.receive("s/1", payload(1, 1)) is Verdict.STALE  # not this round
    assert a.receive("s/1", payload(1, 0)) is Verdict.ACCEPTED
    assert a.receive("s/1", payload(1, 0)) is Verdict.DUPLICATE
    assert a.stats.body_bits[1] == 4 + 1 * 24
    assert a.stats.verdicts[Verdict.FORGED] == 3
    assert a.close_round() == [1]


def test_position_follows_header_and_action() -> None:
    a = actor()
    action = a.actions[1]
    a.receive("s/1", payload(1, 0, pos=(6, 7)))
    from common.action_selector import SensorAction

    dr, dc = SensorAction(action).delta
    assert a.sensor_positions[1] == (6 + dr, 7 + dc)


def test_a_round_0_payload_from_another_start_is_reported_and_still_used(caplog) -> None:
    """Both processes read the Sensor starts from the mission: at round 0 they must agree."""
    a = actor()  # the mission puts Sensor 1 at (5, 5)
    assert a.receive("s/1", payload(1, 0, pos=(9, 4))) is Verdict.ACCEPTED
    assert a.stats.start_mismatches == {1: (9, 4)}
    assert "same mission file" in caplog.text
    b = actor()
    b.receive("s/1", payload(1, 0, pos=(5, 5)))
    b.close_round()
    b.plan(1, [1])
    b.receive("s/1", payload(1, 1, pos=(12, 12)))  # later rounds: moves are the Sensor's
    assert b.stats.start_mismatches == {}


def test_plan_avoids_an_obstacle_the_actor_saw_when_everything_looks_blocked() -> None:
    """A coarse mean 0.75 > eps over the whole 7 x 7 map makes every route look blocked
    (variance 0.05: at most 45 % of it free by Cantelli's bound, a wall for the default
    planner too); the Actor has seen (0, 1) is a real obstacle and (1, 0) free."""
    base = Params(start=(0, 0), goal=(0, 6), T=5, actor_view=3)
    for avoid, second in ((True, (1, 0)), (False, (0, 1))):
        p = base.replace(avoid_observed_obstacles=avoid)
        fmt = PayloadFormat.from_params(p)
        a = ActorLogic(params=p, codebook=CB, fmt=fmt, map_shape=(7, 7), selection=None,
                       sensor_starts={1: (3, 3)})
        a.observe(np.array([0, 1, 7, 8]), np.array([0.0, 1.0, 0.0, 0.0]))
        assert a.observed_blocked.sum() == 1 and a.observed_blocked[0, 1]
        a.plan(0, [1])
        msg = SensorMessage(sensor_id=1, t=0, position=(3, 3), theta=10,
                            mean=np.full(1, 0.75), variance=np.full(1, 0.05))
        assert a.receive("s/1", encode_message(msg, CB, fmt)) is Verdict.ACCEPTED
        a.close_round()
        assert a.estimate()[0, 2] > p.eps  # the straight route looks blocked too
        a.plan(1, [1])
        assert a.path[1] == second, (avoid, a.path)

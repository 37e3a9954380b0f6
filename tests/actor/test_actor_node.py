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

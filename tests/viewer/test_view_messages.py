"""The view messages (common/view_messages.py): round trips, quantisation worked by hand,
and every defect of untrusted bytes as a ViewMessageError naming its field."""

from __future__ import annotations

import contextlib

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.view_messages import (
    UNSEEN,
    EndView,
    LinkView,
    MapView,
    RoundView,
    ViewEvent,
    ViewMessageError,
    decode_view,
    encode_view,
)


def maps() -> MapView:
    xhat = np.array([[0.0, 0.5], [1.0, 0.2]])
    h = np.array([[1.0, 0.0], [0.25, 2.0]])  # 2.0 is clipped to 1
    exact = np.array([[np.nan, 1.0], [0.5, np.nan]])
    return MapView.from_arrays(xhat, h, exact)


def round_view(**kw) -> RoundView:
    base = dict(
        t=3, horizon=61, max_steps=1000, shape=(4, 5), start=(0, 0), goal=(3, 4),
        actor=(1, 1), plan=((1, 1), (2, 2), (3, 4)), route=((0, 0), (1, 1)),
        sensors={1: (2, 3), 2: (0, 4)}, trails={1: ((2, 2), (2, 3)), 2: ()},
        active=(1, 2), accepted=(1,), bits_received={1: 120, 2: 64},
        bits_accepted={1: 120, 2: 0}, links={1: LinkView(400, 1000.0), 2: LinkView()},
        events=(ViewEvent("joined", 2), ViewEvent("stale", None, 3)),
        verdicts={"accepted": 7, "stale": 3}, plan_s=0.012, wait_s=0.25, close_s=0.001,
        deadline_hit=True, maps=None)
    return RoundView(**{**base, **kw})


def test_quantised_maps_worked_by_hand() -> None:
    m = maps()
    assert m.shape == (2, 2)
    assert list(m.xhat) == [0, 128, 255, 51]  # round(255 v): 127.5 -> 128, 51.0
    assert list(m.h) == [255, 0, 64, 255]  # 63.75 -> 64, 2.0 clipped to 1
    assert list(m.seen) == [UNSEEN, 254, 127, UNSEEN]  # round(254 v), 255 = not seen
    xhat, h, seen = m.arrays()
    assert xhat[0, 1] == pytest.approx(128 / 255) and h[1, 0] == pytest.approx(64 / 255)
    assert np.isnan(seen[0, 0]) and seen[0, 1] == 1.0 and seen[1, 0] == 0.5


def test_round_and_end_views_round_trip() -> None:
    for msg in (round_view(), round_view(maps=maps()), round_view(events=(), trails={}),
                EndView(steps=287, cost=92.94, bits_total=10212, reached_goal=True,
                        interrupted=False, maps=maps()),
                EndView(steps=1, cost=0.0, bits_total=0, reached_goal=False,
                        interrupted=True)):
        assert decode_view(encode_view(msg)) == msg


def raw(msg) -> dict:
    return msgpack.unpackb(encode_view(msg), raw=False)


ROUND_FIELDS = sorted(raw(round_view(maps=maps())))
END_FIELDS = sorted(raw(EndView(1, 1.0, 1, True, False, maps())))


@pytest.mark.parametrize("name", ROUND_FIELDS)
def test_a_round_field_missing_or_of_the_wrong_type_is_named(name) -> None:
    good = raw(round_view(maps=maps()))
    missing = {k: v for k, v in good.items() if k != name}
    with pytest.raises(ViewMessageError) as e:
        decode_view(msgpack.packb(missing))
    assert e.value.field == name
    if name == "maps":
        return  # nil is a valid maps field; a wrong type is tested below
    with pytest.raises(ViewMessageError) as e:
        decode_view(msgpack.packb({**good, name: {"x": "not it"}}))
    assert e.value.field == name


@pytest.mark.parametrize("name", END_FIELDS)
def test_an_end_field_missing_is_named(name) -> None:
    good = raw(EndView(1, 1.0, 1, True, False, maps()))
    with pytest.raises(ViewMessageError) as e:
        decode_view(msgpack.packb({k: v for k, v in good.items() if k != name}))
    assert e.value.field == name


@pytest.mark.parametrize(("name", "value", "field"), [
    ("actor", [4, 0], "actor"),  # row 4 is off a 4-row map
    ("plan", [1, 1, 2], "plan"),  # an odd flat path
    ("route", [0, -1], "route"),
    ("sensors", [[1, 2]], "sensors"),  # a row of 2, not [id, r, c]
    ("sensors", [[0, 1, 1]], "sensors"),  # Sensor id 0
    ("trails", [[1, [9, 9]]], "trails"),
    ("active", [256], "active"),
    ("bits", [[1, -5, 0]], "bits"),
    ("links", [[1, 400, "fast"]], "links"),
    ("events", [["", None, 1]], "events"),
    ("events", [["joined", 1]], "events"),
    ("verdicts", {"stale": 1.5}, "verdicts"),
    ("plan_s", float("nan"), "plan_s"),
    ("wait_s", -1.0, "wait_s"),
    ("deadline_hit", 1, "deadline_hit"),
    ("shape", [0, 5], "shape"),
    ("t", True, "t"),
    ("maps", {"shape": [2, 2], "xhat": b"\0" * 3, "h": b"\0" * 4, "seen": b"\0" * 4},
     "maps.xhat"),
    ("maps", {"shape": [2], "xhat": b"", "h": b"", "seen": b""}, "maps.shape"),
    ("maps", [1, 2], "maps"),
    ("version", 2, "version"),
    ("kind", "plan", "kind"),
])
def test_a_bad_value_is_named(name, value, field) -> None:
    with pytest.raises(ViewMessageError) as e:
        decode_view(msgpack.packb({**raw(round_view()), name: value}, use_bin_type=True))
    assert e.value.field == field
    assert field in str(e.value)


@pytest.mark.parametrize("data", [b"", b"\xc1", msgpack.packb([1, 2]), msgpack.packb(7)])
def test_bytes_that_are_no_message_are_named_message(data) -> None:
    with pytest.raises(ViewMessageError) as e:
        decode_view(data)
    assert e.value.field == "message"


@settings(derandomize=True, max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes_raise_only_the_typed_error(data) -> None:
    with contextlib.suppress(ViewMessageError):
        decode_view(data)


@settings(derandomize=True, max_examples=200, deadline=None)
@given(st.integers(0, len(encode_view(round_view(maps=maps()))) - 1), st.integers(0, 255))
def test_a_flipped_byte_decodes_or_raises_the_typed_error(at, value) -> None:
    data = bytearray(encode_view(round_view(maps=maps())))
    data[at] = value
    with contextlib.suppress(ViewMessageError):
        decode_view(bytes(data))

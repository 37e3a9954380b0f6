"""The Actor's plan message: round trip, bad bytes give MessageError only, keys."""

from __future__ import annotations

import contextlib

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.messages import MessageError, PlanMessage, sensor_id_from_key, sensor_key

cells = st.tuples(st.integers(0, 4000), st.integers(0, 4000))


@settings(derandomize=True, deadline=None, max_examples=200)
@given(
    t=st.integers(0, 2**31),
    path=st.lists(cells, max_size=80),
    actions=st.dictionaries(st.integers(0, 255), st.integers(0, 4), max_size=8),
    done=st.booleans(),
)
def test_round_trip(t, path, actions, done) -> None:
    msg = PlanMessage(t=t, path=tuple(path), actions=actions, done=done)
    assert PlanMessage.decode(msg.encode()) == msg


def test_layout_is_a_flat_array() -> None:
    msg = PlanMessage(t=3, path=((1, 2), (1, 3)), actions={2: 4, 1: 0})
    assert msgpack.unpackb(msg.encode()) == [1, 3, False, [1, 2, 1, 3], [1, 0, 2, 4]]
    assert len(msg.encode()) == 14


@settings(derandomize=True, deadline=None, max_examples=400)
@given(st.binary(max_size=64))
def test_random_bytes_only_raise_message_error(data: bytes) -> None:
    with contextlib.suppress(MessageError):
        PlanMessage.decode(data)


@pytest.mark.parametrize(
    ("obj", "needle"),
    [
        ([2, 0, False, [], []], "version"),
        ([1, -1, False, [], []], "round"),
        ([1, 0, 1, [], []], "done"),
        ([1, 0, False, [1], []], "path"),
        ([1, 0, False, [], [1, "x"]], "actions"),
        ({"t": 1}, "5-element"),
    ],
)
def test_bad_fields_are_named(obj, needle: str) -> None:
    with pytest.raises(MessageError, match=needle):
        PlanMessage.decode(msgpack.packb(obj))


def test_sensor_keys() -> None:
    assert sensor_key(7) == "s/7"
    assert sensor_id_from_key("s/7") == 7
    assert sensor_id_from_key("s/x") is None
    assert sensor_id_from_key("p") is None
    assert sensor_id_from_key("s/12345") is None
    # str.isdigit() holds for these, but they are not ids as sensor_key writes them
    for tail in ("\u00b2", "\u0663", "\uff17", "001", "0", "256", ""):
        assert sensor_id_from_key("s/" + tail) is None, tail


def test_the_actor_ignores_presence_tokens_that_are_not_sensor_ids() -> None:
    """A token l/s/\u00b3 (str.isdigit, but no int) must not kill the Actor's join wait."""
    from actor.runtime import ActorRuntime
    from common.mission import mission_from_mapping
    from common.transport.bus import InMemoryHub

    hub = InMemoryHub()
    rt = ActorRuntime(mission_from_mapping({"mission": {"method": "tde", "sensors": 1}}),
                      hub.bus("actor"))
    for tail in ("\u00b3", "01", "1"):
        hub.bus(f"n{tail}").declare_token(f"l/s/{tail}")
    assert rt.alive_ids() == {1}

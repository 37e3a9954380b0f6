"""STATUSTEXTs longer than 50 characters go out as MAVLink 2 chunks (``id`` and
``chunk_seq``), split at word boundaries where possible; receivers put them together."""

from __future__ import annotations

import re

import pytest
from hypothesis import given
from hypothesis import strategies as st

from sensor.vehicle_telemetry import StatusTextAssembler
from sim.vehicle.telemetry import STATUSTEXT_LEN, statustext_chunks
from tests.vehicle.mavlink_helpers import SYSID, ml

LONG = "TDE_STEP to 2147484000 ms is past the 2147483647 ms (24.8 days) an ack can carry"


class Msg:
    """A received STATUSTEXT as pymavlink decodes it (text without the NUL padding)."""

    def __init__(self, text: bytes, text_id: int, seq: int) -> None:
        self.text, self.id, self.chunk_seq = text.decode("ascii"), text_id, seq


def reassemble(chunks: list[bytes], text_id: int = 7) -> str | None:
    a = StatusTextAssembler()
    out = [a.add(Msg(c, text_id if len(chunks) > 1 else 0, i)) for i, c in enumerate(chunks)]
    assert all(o is None for o in out[:-1])
    return out[-1]


def test_a_short_text_is_one_chunk() -> None:
    assert statustext_chunks("Landed, disarmed") == [b"Landed, disarmed"]
    assert statustext_chunks("x" * 50) == [b"x" * 50]


def test_a_long_text_splits_at_a_word_and_pads_the_chunk() -> None:
    chunks = statustext_chunks(LONG)
    assert chunks == [b"TDE_STEP to 2147484000 ms is past the 2147483647 ".ljust(50),
                      b"ms (24.8 days) an ack can carry"]
    assert reassemble(chunks) == LONG


def test_a_word_longer_than_half_a_chunk_is_cut() -> None:
    text = "a " + "b" * 120
    chunks = statustext_chunks(text)
    assert [len(c) for c in chunks] == [50, 50, 22]
    assert b"".join(chunks) == text.encode() and reassemble(chunks) == text


def test_a_last_chunk_of_exactly_50_is_followed_by_an_empty_one() -> None:
    chunks = statustext_chunks("y" * 100)
    assert chunks == [b"y" * 50, b"y" * 50, b""]  # a receiver needs a NUL to know the end
    assert reassemble(chunks) == "y" * 100


@given(st.text(alphabet="ab ,.", max_size=400))
def test_chunks_are_full_but_the_last_and_reassemble(text) -> None:
    chunks = statustext_chunks(text)
    if len(text) <= STATUSTEXT_LEN:
        assert chunks == [text.encode()]
    else:
        assert all(len(c) == STATUSTEXT_LEN for c in chunks[:-1]) and len(chunks[-1]) < 50
    got = reassemble(chunks)
    # the text comes back, except that a run of spaces at a split may become one space
    assert re.sub(" +", " ", got) == re.sub(" +", " ", text) and len(got) <= len(text)


def test_a_missing_chunk_is_marked_and_the_pending_texts_are_bounded() -> None:
    chunks = statustext_chunks("z" * 120)
    a = StatusTextAssembler(keep=2)
    assert a.add(Msg(chunks[0], 3, 0)) is None
    assert a.add(Msg(chunks[2], 3, 2)) == "z" * 50 + " ... " + "z" * 20
    for text_id in range(10, 20):
        a.add(Msg(chunks[0], text_id, 0))
    assert len(a._pending) == 2


@pytest.mark.mavlink
def test_the_vehicle_sends_chunks_that_pymavlink_receives(launch) -> None:
    v, c = launch()
    c.drain()
    v.statustext(ml.MAV_SEVERITY_WARNING, LONG)
    v.statustext(ml.MAV_SEVERITY_WARNING, LONG)
    got = [c.recv("STATUSTEXT") for _ in range(4)]
    assert [(m.chunk_seq, m.get_srcSystem()) for m in got] == [(0, SYSID), (1, SYSID)] * 2
    ids = [m.id for m in got]
    assert ids[0] == ids[1] != 0 and ids[2] == ids[3] != ids[0]  # one id per text
    a = StatusTextAssembler()
    assert [a.add(m) for m in got] == [None, LONG, None, LONG]

"""The Actor's payload log: framing, torn and garbled tails, fsync, and replay equivalence.

The replay tests run an uninterrupted mission over the in-memory hub with a log, then
replay the log (whole, or cut at every round boundary and inside rounds) into a fresh
Actor with no Sensors and check that it reaches the same state as the live run.
"""

from __future__ import annotations

import dataclasses
import struct
import zlib
from pathlib import Path

import msgpack
import pytest

from actor.payload_log import (
    MAGIC,
    PayloadLog,
    PayloadLogError,
    frame,
    logged_rounds,
    parse_log,
    read_log,
)
from actor.replay import ReplayError, digest_of, open_payload_log
from actor.runtime import run_actor
from common.transport.bus import InMemoryHub
from tests.runtime.test_launch import in_process, small


def write_sample(path: Path, fsync=lambda fd: None) -> PayloadLog:
    plog, contents = PayloadLog.open(path, "abc", fsync=fsync)
    assert contents.records == () and contents.skipped_bytes == 0
    plog.begin_round(0, [1, 2])
    plog.payload(0, "s/1", b"\x01\x02")
    plog.payload(0, "s/2", b"")
    plog.end_round(0, (3, 4))
    plog.begin_round(1, [2])
    plog.payload(1, "s/2", bytes(range(256)))
    return plog


def test_round_trip_by_hand_worked_bytes(tmp_path) -> None:
    path = tmp_path / "a.log"
    write_sample(path).close()
    data = path.read_bytes()
    # hand-built image: magic, then length + CRC32 + msgpack body per record
    body = msgpack.packb(["mission", "abc"], use_bin_type=True)
    head = MAGIC + struct.pack(">II", len(body), zlib.crc32(body)) + body
    assert data.startswith(head)
    c = read_log(path)
    assert c.digest == "abc" and c.skipped_bytes == 0 and c.valid_bytes == len(data)
    assert [r.kind for r in c.records] == ["begin", "payload", "payload", "end", "begin",
                                           "payload"]
    rounds = logged_rounds(c)
    assert rounds[0].active == (1, 2) and rounds[0].position == (3, 4)
    assert rounds[0].payloads == (("s/1", b"\x01\x02"), ("s/2", b""))
    assert rounds[1].position is None and rounds[1].payloads == (("s/2", bytes(range(256))),)


@pytest.mark.parametrize("record", [
    ["payload", float("inf"), "s/1", b"x"],   # int(inf): OverflowError
    ["begin", 1, [float("-inf")]],
    ["end", 1, [float("inf"), 0]],
    ["end", 1, {"a": 0, "b": 1}],             # a map as the position: KeyError
])
def test_a_well_framed_record_with_hostile_values_ends_the_log_there(tmp_path, record) -> None:
    """A record with a valid CRC but values no record can have is garbled: the log ends
    before it, as for a torn tail (no OverflowError or KeyError out of the reader)."""
    path = tmp_path / "a.log"
    write_sample(path).close()
    good = path.read_bytes()
    path.write_bytes(good + frame(record))
    c = read_log(path)
    assert c.valid_bytes == len(good) and c.skipped_bytes == len(frame(record))
    assert len(c.records) == 6


def test_torn_last_record_is_skipped_and_cut_off_on_reopen(tmp_path) -> None:
    path = tmp_path / "a.log"
    write_sample(path).close()
    full = path.read_bytes()
    last = frame(["payload", 1, "s/2", bytes(range(256))])
    for cut in (1, 4, 8, 9, len(last) - 1):  # torn inside the frame header and the body
        path.write_bytes(full[:-cut])
        c = read_log(path)
        assert len(c.records) == 5 and c.skipped_bytes == len(last) - cut
        plog, _c2 = PayloadLog.open(path, "abc", fsync=lambda fd: None)
        plog.end_round(1, (5, 5))
        plog.close()
        again = read_log(path)
        assert again.skipped_bytes == 0 and again.records[-1].kind == "end"
        assert len(again.records) == 6  # the torn record is gone, the new one follows


@pytest.mark.parametrize("garbage", [b"\x00" * 3, b"\xff" * 40, frame(["end", 9])[:-1] + b"x",
                                     frame(["nonsense", 1]), frame(["mission", "other"]),
                                     struct.pack(">II", 1 << 30, 0) + b"abc"])
def test_garbage_tail_is_detected(tmp_path, garbage: bytes) -> None:
    path = tmp_path / "a.log"
    write_sample(path).close()
    good = path.read_bytes()
    path.write_bytes(good + garbage)
    c = read_log(path)
    assert c.valid_bytes == len(good) and c.skipped_bytes == len(garbage)
    assert len(c.records) == 6


def test_a_flipped_bit_in_the_middle_drops_everything_after_it(tmp_path) -> None:
    path = tmp_path / "a.log"
    write_sample(path).close()
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x10
    c = parse_log(bytes(data))
    assert 0 < len(c.records) < 6 and c.skipped_bytes > 0


def test_fsync_is_called_at_round_begin_and_end_only(tmp_path) -> None:
    calls: list[int] = []
    plog = write_sample(tmp_path / "a.log", fsync=calls.append)
    # mission record, begin 0, end 0, begin 1: payload records wait for the round's end
    assert len(calls) == 4 == plog.fsyncs
    plog.begin_round(2, [], sync=False)
    assert len(calls) == 4
    plog.close()


def test_bad_files_raise_typed_errors(tmp_path) -> None:
    path = tmp_path / "a.log"
    path.write_bytes(b"NOTALOG!")
    with pytest.raises(PayloadLogError, match="not a tde payload log"):
        read_log(path)
    with pytest.raises(PayloadLogError, match="cannot read"):
        read_log(tmp_path / "missing.log")
    write_sample(tmp_path / "b.log").close()
    with pytest.raises(PayloadLogError, match="another mission"):
        PayloadLog.open(tmp_path / "b.log", "xyz")
    out_of_order = tmp_path / "c.log"
    out_of_order.write_bytes(MAGIC + frame(["mission", "abc"]) + frame(["begin", 1, []]))
    with pytest.raises(PayloadLogError, match="out of order"):
        logged_rounds(read_log(out_of_order))


# ------------------------------------------------------------------ replay
@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """An uninterrupted in-process mission with a payload log."""
    path = tmp_path_factory.mktemp("log") / "actor.log"
    mission = small()
    plog, rounds, _ = open_payload_log(path, mission)
    assert rounds == []
    run, _reports = in_process(mission, payload_log=plog)
    plog.close()
    return mission, path, run


def replay(mission, path: Path):
    quiet = dataclasses.replace(mission, join_timeout_s=0.05, round_deadline_s=0.05)
    plog, rounds, _ = open_payload_log(path, quiet)
    try:
        return run_actor(quiet, InMemoryHub().bus("actor"), baseline=False,
                         payload_log=plog, recovered=rounds)
    finally:
        plog.close()


SAME = ("actor_path", "cost", "steps", "bits_total", "bits_per_sensor", "uplink_bytes",
        "downlink_bytes", "rejected", "reached_goal", "path_length")


def test_replaying_the_whole_log_gives_the_live_result(live, tmp_path) -> None:
    mission, path, run = live
    copy = tmp_path / "copy.log"
    copy.write_bytes(path.read_bytes())
    again = replay(mission, copy)
    for key in SAME:
        assert again.summary[key] == run.summary[key], key
    rec = again.summary["runtime"]["recovery"]
    assert rec["replayed_rounds"] == run.summary["steps"]
    assert rec["replayed_payloads"] == run.summary["verdicts"]["accepted"] > 0
    assert (again.result.estimate == run.result.estimate).all()


def test_replaying_a_cut_log_resumes_from_the_same_state(live, tmp_path) -> None:
    """Cut after round 2's end: the replay's Actor path is the live one's prefix."""
    mission, path, run = live
    c = read_log(path)
    ends = [i for i, r in enumerate(c.records) if r.kind == "end"]
    cut = ends[2] + 1
    data = MAGIC + frame(["mission", digest_of(mission)])
    for r in c.records[:cut]:
        if r.kind == "begin":
            data += frame(["begin", r.t, list(r.active)])
        elif r.kind == "payload":
            data += frame(["payload", r.t, r.key, r.payload])
        else:
            data += frame(["end", r.t, list(r.position)])
    short = tmp_path / "short.log"
    short.write_bytes(data + b"\x00\x00\x01")  # and a torn tail
    again = replay(mission, short)
    # no Sensor answers after the restart, so the rest of the mission runs uninformed
    assert again.summary["actor_path"][:4] == run.summary["actor_path"][:4]
    assert again.summary["runtime"]["recovery"]["replayed_rounds"] == 3


def test_a_log_that_does_not_replay_is_refused(live, tmp_path) -> None:
    mission, path, _run = live
    c = read_log(path)
    data = MAGIC + frame(["mission", digest_of(mission)])
    data += frame(["begin", 0, list(c.records[0].active)]) + frame(["end", 0, [0, 0]])
    bad = tmp_path / "bad.log"
    bad.write_bytes(data)
    with pytest.raises(ReplayError, match="replays to"):
        replay(mission, bad)


# ------------------------------------------------------------------ rejection counters
def test_end_records_carry_rejection_counts_and_bad_counts_are_garbage(tmp_path) -> None:
    path = tmp_path / "c.log"
    plog, _ = PayloadLog.open(path, "abc", fsync=lambda fd: None)
    plog.begin_round(0, [1])
    plog.end_round(0, (3, 4), {"malformed": 5, "unknown_sender": 2})
    plog.begin_round(1, [1])
    plog.end_round(1, (3, 5))  # no counts: the older record form still reads
    plog.close()
    rounds = logged_rounds(read_log(path))
    assert rounds[0].counts == {"malformed": 5, "unknown_sender": 2}
    assert rounds[1].counts is None and rounds[1].position == (3, 5)
    for bad in ({"stale": -1}, {"stale": True}, {"stale": 1.5}, {3: 1}, [1, 2]):
        data = path.read_bytes() + frame(["begin", 2, [1]]) + frame(["end", 2, [3, 6], bad])
        c = parse_log(data)
        assert len(c.records) == 5 and c.skipped_bytes > 0, bad  # the bad end is garbage


def test_a_restarted_actor_carries_on_the_rejection_counts(tmp_path) -> None:
    """Garbage, forged and unknown-sender traffic during a logged mission: the end records
    count it; an Actor replaying a log cut after round 3 starts from round 3's counts."""
    import threading
    import time

    import numpy as np

    from common.codebook import default_codebook
    from common.codec import PayloadFormat, SensorMessage, encode_message
    from tests.runtime.test_launch import start_sensor

    m = small()
    path = tmp_path / "attacked.log"
    plog, _, _ = open_payload_log(path, m)
    hub = InMemoryHub()
    threads = [start_sensor(hub, m, s, {}) for s in m.sensor_ids]
    rogue = hub.bus("rogue")
    forged = encode_message(SensorMessage(sensor_id=2, t=0, position=(10, 10), theta=10,
                                          mean=np.array([0.5]), variance=np.array([0.0])),
                            default_codebook(), PayloadFormat.from_params(m.run_params()))
    stop = threading.Event()

    def attack() -> None:
        while not stop.is_set():
            rogue.publish("s/1", b"\xff" * 40)
            rogue.publish("s/1", forged)
            rogue.publish("s/77", b"hello")
            time.sleep(0.002)

    attacker = threading.Thread(target=attack, daemon=True)
    attacker.start()
    live = run_actor(m, hub.bus("actor"), baseline=False, payload_log=plog)
    stop.set()
    attacker.join(5)
    for th in threads:
        th.join(10)
    plog.close()
    rounds = logged_rounds(read_log(path))
    counts = [r.counts for r in rounds]
    assert all(c is not None for c in counts)
    for key in ("malformed", "forged", "unknown_sender"):
        series = [c[key] for c in counts]
        assert series == sorted(series) and series[-1] > 0, key  # cumulative, non-zero
        assert series[-1] <= (live.summary["verdicts"].get(key)
                              or live.summary["runtime"].get(key)), key
    c = read_log(path)
    ends = [i for i, r in enumerate(c.records) if r.kind == "end"]
    cut = tmp_path / "cut.log"
    cut.write_bytes(path.read_bytes()[:_offset_after(path, ends[3])])
    again = replay(m, cut)
    logged = rounds[3].counts
    assert logged["malformed"] > 0
    assert again.summary["verdicts"]["malformed"] == logged["malformed"]
    assert again.summary["verdicts"]["forged"] == logged["forged"]
    assert again.summary["runtime"]["unknown_sender"] == logged["unknown_sender"]
    # the wire totals too: every message, not only the accepted ones the replay re-counts
    # (nothing new arrives after the replay: the hub is empty)
    accepted = sum(len(r.payloads) for r in rounds[:4])
    assert logged["uplink_messages"] > accepted
    assert again.summary["wire"]["uplink_messages"] == logged["uplink_messages"]
    assert again.summary["wire"]["uplink_payload_bytes"] == logged["uplink_payload_bytes"]
    for sid in m.sensor_ids:
        assert again.summary["links"][str(sid)]["received_bits"] == logged[f"received_bits/{sid}"]
    assert logged["received_bits/1"] > again.summary["links"]["1"]["accepted_bits"]


def _offset_after(path: Path, index: int) -> int:
    """Byte offset just past record ``index`` of the log at ``path``."""
    data = path.read_bytes()
    pos = len(MAGIC)
    for _ in range(index + 2):  # the mission record, then records 0..index
        length = struct.unpack(">I", data[pos:pos + 4])[0]
        pos += 8 + length
    return pos

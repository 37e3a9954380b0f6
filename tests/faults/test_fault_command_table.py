"""The fault table (common/mission/faults.py) and the link model's schedule (drop, rate).

Every field of ``[[fault]]`` and ``--fault`` refused with a message naming the file (or
``--fault``), the entry's index and the field; the schedule's losses and rate changes
worked by hand on the token bucket.
"""

from __future__ import annotations

import numpy as np
import pytest

from common.mission import Mission, MissionError, mission_from_mapping
from common.mission.faults import Fault, cli_faults, faults_as_tables, parse_fault_spec
from common.transport.link_model import (
    DropReason,
    LinkBudget,
    LinkChange,
    LinkSchedule,
    ThrottledBus,
    TokenBucketLink,
)


def mission(*faults: dict, sensors: int = 2, **extra) -> Mission:
    return mission_from_mapping({"mission": {"sensors": sensors, **extra},
                                 "fault": list(faults)}, source="m.toml")


def test_every_kind_reads_back_with_its_fields() -> None:
    m = mission({"kind": "kill", "sensor": 2, "round": 5, "restart_after_s": 3},
                {"kind": "kill", "sensor": 1, "round": 2, "restart_round": 9},
                {"kind": "freeze", "sensor": 1, "round": 4, "duration_s": 2.5},
                {"kind": "drop", "sensor": 2, "round": 3, "percent": 40, "until_round": 6},
                {"kind": "partition", "sensor": 2, "round": 7, "duration_s": 4},
                {"kind": "restart-actor", "round": 8},
                {"kind": "rate", "sensor": 1, "round": 5, "bits_per_round": 300})
    f = m.faults
    assert [x.kind for x in f] == ["kill", "kill", "freeze", "drop", "partition",
                                   "restart-actor", "rate"]
    assert [x.index for x in f] == [1, 2, 3, 4, 5, 6, 7] and {x.origin for x in f} == {"m.toml"}
    assert f[0].restart_after_s == 3.0 and f[1].restart_round == 9 and f[2].duration_s == 2.5
    assert (f[3].percent, f[3].until_round) == (40.0, 6) and f[5].sensor is None
    assert f[6].link_fields == {"bits_per_round": 300}
    # the --fault form gives the same entries
    specs = ["kill:sensor=2,round=5,restart_after_s=3", "drop:sensor=2,round=3,percent=40,"
             "until_round=6", "restart-actor:round=8", "rate:sensor=1,round=5,bits_per_round=300"]
    same = [f[0], f[3], f[5], f[6]]
    for got, want in zip(cli_faults(specs), same, strict=True):
        assert got.table() == want.table() and got.origin == "--fault"
    assert faults_as_tables([f[0]]) == [{"kind": "kill", "round": 5, "sensor": 2,
                                         "restart_after_s": 3.0}]


@pytest.mark.parametrize(("entry", "says"), [
    ({"sensor": 1, "round": 2}, "field 'kind' is required"),
    ({"kind": "boom", "sensor": 1, "round": 2}, "field 'kind' must be one of"),
    ({"kind": "kill", "sensor": 1}, "field 'round' is required"),
    ({"kind": "kill", "round": 2}, "field 'sensor' is required"),
    ({"kind": "kill", "sensor": 0, "round": 2}, "field 'sensor' must be an integer in 1..255"),
    ({"kind": "kill", "sensor": 1, "round": 0}, "field 'round' must be an integer in 1.."),
    ({"kind": "kill", "sensor": 1, "round": 2.5}, "field 'round' must be an integer"),
    ({"kind": "kill", "sensor": 1, "round": 2, "restart_after_s": -1},
     "field 'restart_after_s' must be a positive number"),
    ({"kind": "kill", "sensor": 1, "round": 4, "restart_round": 4},
     "field 'restart_round' must be an integer in 5.."),
    ({"kind": "kill", "sensor": 1, "round": 2, "restart_after_s": 1, "restart_round": 5},
     "'restart_after_s' and 'restart_round' exclude each other"),
    ({"kind": "kill", "sensor": 1, "round": 2, "duration_s": 1}, "unknown field 'duration_s'"),
    ({"kind": "freeze", "sensor": 1, "round": 2}, "field 'duration_s' is required"),
    ({"kind": "freeze", "sensor": 1, "round": 2, "duration_s": "3"},
     "field 'duration_s' must be a positive number"),
    ({"kind": "drop", "sensor": 1, "round": 2}, "field 'percent' is required"),
    ({"kind": "drop", "sensor": 1, "round": 2, "percent": 0}, "field 'percent' must be a pos"),
    ({"kind": "drop", "sensor": 1, "round": 2, "percent": 101}, "field 'percent' must lie in"),
    ({"kind": "drop", "sensor": 1, "round": 5, "percent": 5, "until_round": 4},
     "field 'until_round' must be an integer in 5.."),
    ({"kind": "partition", "sensor": 1, "round": 2}, "field 'duration_s' is required"),
    ({"kind": "restart-actor", "round": 2, "sensor": 1}, "unknown field 'sensor'"),
    ({"kind": "rate", "sensor": 1, "round": 2}, "needs at least one of 'rate_bps'"),
    ({"kind": "rate", "sensor": 1, "round": 2, "rate_bps": 0}, "field 'rate_bps' must be a"),
    ({"kind": "rate", "sensor": 1, "round": 2, "burst_bits": 0}, "field 'burst_bits' must be"),
    ({"kind": "rate", "sensor": 1, "round": 2, "bits_per_round": True},
     "field 'bits_per_round' must be an integer"),
])
def test_every_bad_field_is_named_with_the_file_and_the_entry(entry, says) -> None:
    ok = {"kind": "restart-actor", "round": 1}
    with pytest.raises(MissionError) as e:
        mission(ok, entry)
    assert str(e.value).startswith("m.toml: [[fault]] #2") and says in str(e.value), e.value


@pytest.mark.parametrize(("entry", "says"), [
    ({"kind": "kill", "sensor": 3, "round": 2}, "field 'sensor' 3 is not a Sensor of this"),
    ({"kind": "freeze", "sensor": 1, "round": 61, "duration_s": 1}, "past T = 60"),
    ({"kind": "partition", "sensor": 1, "round": 2, "duration_s": 10},
     "must be below actor_lost_s = 10"),
    ({"kind": "rate", "sensor": 1, "round": 2, "rate_bps": 800},
     "rate_bps and burst_bits: give both"),
])
def test_what_needs_the_mission_is_checked_against_it(entry, says) -> None:
    with pytest.raises(MissionError) as e:
        mission(entry)
    assert str(e.value).startswith("m.toml: ") and "#1" in str(e.value) and says in str(e.value)
    # ... and fewer Sensors on the command line refuse a fault on a Sensor left out
    if entry["kind"] == "kill":
        with pytest.raises(MissionError, match="not a Sensor"):
            mission({**entry, "sensor": 2}, sensors=3).override(sensors=1)


def test_the_compact_form_errors_name_fault_and_its_index() -> None:
    with pytest.raises(MissionError, match=r"^--fault: #2 \('kill:sensor=x,round=1'\) "
                                           r"field 'sensor' must be an integer"):
        cli_faults(["restart-actor:round=3", "kill:sensor=x,round=1"])
    for text, says in [("bogus", "expected KIND:key=value"),
                       ("kill:sensor", "'sensor' is not KEY=VALUE"),
                       ("kill:sensor=1,sensor=2,round=3", "field 'sensor' given twice"),
                       ("freeze:sensor=1,round=2", "field 'duration_s' is required")]:
        with pytest.raises(MissionError, match=r"^--fault: #1") as e:
            parse_fault_spec(text, 1)
        assert says in str(e.value)


def test_rate_faults_build_on_each_other_in_round_order() -> None:
    m = mission({"kind": "rate", "sensor": 1, "round": 6, "bits_per_round": 200},
                {"kind": "rate", "sensor": 1, "round": 3, "rate_bps": 800, "burst_bits": 400},
                {"kind": "drop", "sensor": 2, "round": 3, "percent": 10})
    (f1, l1), (f2, l2) = m.link_faults(1)
    assert (f1.round, l1.rate_bps, l1.burst_bits, l1.bits_per_round) == (3, 800, 400, None)
    assert (f2.round, l2.rate_bps, l2.burst_bits, l2.bits_per_round) == (6, 800, 400, 200)
    assert [f.kind for f, _ in m.link_faults(2)] == ["drop"]


# ------------------------------------------------------------------ the link model's schedule
def test_a_drop_schedule_loses_every_payload_in_its_window_and_counts_them() -> None:
    link = TokenBucketLink(LinkBudget(), clock=lambda: 0.0)
    sched = LinkSchedule(link, [LinkChange("fault #1", first=3, last=5, loss=1.0)],
                         np.random.default_rng([0, 1]))
    kept = []
    for t in range(9):
        sched.enter(t)
        d = link.offer(96, now=float(t), round=t)
        sched.note(d)
        kept.append(not d.dropped)
    assert kept == [True, True, True, False, False, False, True, True, True]
    assert sched.report() == [{"name": "fault #1", "first": 3, "last": 5, "offered": 3,
                               "dropped": 3, "dropped_by": {"loss": 3}}]


def test_partial_loss_is_reproducible_from_the_seed_and_about_the_rate() -> None:
    def run(seed: int) -> list[bool]:
        link = TokenBucketLink(LinkBudget(), clock=lambda: 0.0)
        sched = LinkSchedule(link, [LinkChange("f", first=0, loss=0.3)],
                             np.random.default_rng([seed, 2]))
        sched.enter(0)
        return [link.offer(8, now=0.0).dropped for _ in range(2000)]

    a, b = run(7), run(7)
    assert a == b and run(8) != a
    # binomial(2000, 0.3): mean 600, sd 20.5; +-5 sd
    assert 497 < sum(a) < 703
    # the same draws, independently: a payload is lost when its uniform draw is < 0.3
    draws = np.random.default_rng([7, 2]).random(2000)
    assert a == [bool(x < 0.3) for x in draws]


def test_a_rate_change_takes_effect_in_its_round_with_the_bucket_level_kept() -> None:
    # 1000 bit/s, bucket 1000 bits; at round 2 (t = 2 s) the rate drops to 100 bit/s and the
    # bucket to 300 bits. Payloads of 200 bits, one per second.
    now = [0.0]
    link = TokenBucketLink(LinkBudget(rate_bps=1000, burst_bits=1000), clock=lambda: now[0])
    new = LinkBudget(rate_bps=100, burst_bits=300, max_delay_s=10)
    sched = LinkSchedule(link, [LinkChange("r", first=2, budget=new)], None)
    out = []
    for t in range(5):
        now[0] = float(t)
        sched.enter(t)
        out.append(link.offer(200, round=t))
    # rounds 0, 1: at once. Round 2: the bucket was full (1000) -> cut to 300, -200 = 100.
    # Round 3: 100 + 100 = 200 tokens: at once, 0 left. Round 4: 100 tokens at t = 4,
    # the 200 bits need 100 more: 1 s at 100 bit/s -> leaves at 5.0
    assert [d.deliver_at for d in out] == [0.0, 1.0, 2.0, 3.0, 5.0]
    assert link.budget == new and link.loss == 0.0


def test_the_throttled_bus_applies_the_schedule_as_each_round_begins() -> None:
    from common.transport.bus import InMemoryHub

    hub = InMemoryHub()
    rx = hub.bus("rx")
    inbox = rx.subscribe("s/1")
    link = TokenBucketLink(LinkBudget(), clock=lambda: 0.0)
    sched = LinkSchedule(link, [LinkChange("d", first=1, last=1, loss=1.0)],
                         np.random.default_rng(0))
    bus = ThrottledBus(hub.bus("tx"), {"s/1": link}, lambda: 0.0, schedule=sched)
    for t in range(3):
        bus.begin_round(t)
        bus.publish("s/1", bytes([t]))
        bus.publish("p", b"x")  # another key: not the link's
    assert [m.payload for m in inbox.drain()] == [b"\x00", b"\x02"]
    assert bus.round == 2 and sched.counts[0]["offered"] == 1
    assert [d.reason for _, d in bus.decisions] == [None, DropReason.LOSS, None]
    bus.close()
    assert Fault(kind="restart-actor", round=1).sensor is None


# ------------------------------------------------------------------ the launcher's side
def test_the_childrens_mission_is_the_users_with_every_fault(tmp_path) -> None:
    from common.mission import load_mission
    from sim.launch_faults import child_faults, children_mission

    user = tmp_path / "in" / "m.toml"
    user.parent.mkdir()
    np.save(user.parent / "map.npy", np.zeros((32, 32)))
    user.write_text('[mission]\nsensors = 2\nmap = "map.npy"\n[params]\nT = 9\n'
                    'start = [3, 3]\ngoal = [28, 28]\n'
                    '[[fault]]\nkind = "freeze"\nsensor = 1\nround = 2\nduration_s = 1\n')
    faults = (*load_mission(user).faults,
              *cli_faults(["drop:sensor=2,round=3,percent=50", "restart-actor:round=4"]))
    out = children_mission(user, child_faults(faults, netns=False), tmp_path / "c.toml")
    m = load_mission(out)
    assert m.map == str(user.parent / "map.npy") and m.grid.shape == (32, 32)
    assert [f.table() for f in m.faults] == [f.table() for f in faults]
    assert [f.index for f in m.faults] == [1, 2, 3]  # "fault #N" of the Sensors' model
    assert m.params.T == 9 and m.sensor_ids == [1, 2]
    # with --netns the drop is iptables': the Sensors' model does not see it
    assert [f.kind for f in child_faults(faults, netns=True)] == ["freeze", "restart-actor"]


def test_netns_is_refused_without_root_before_anything_starts(monkeypatch) -> None:
    from common.errors import UserError
    from sim.launch_netns import check_netns

    monkeypatch.setattr("os.geteuid", lambda: 1000)
    with pytest.raises(UserError, match=r"^--netns: network namespaces need root"):
        check_netns(mission(), [], vehicles=False)

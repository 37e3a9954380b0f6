"""The link model: hand-computed token-bucket arithmetic, per-round budgets, accounts, buses.

Virtual time everywhere except the one real-time scheduler test.
"""

from __future__ import annotations

import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.errors import TdeError
from common.transport.bus import InMemoryHub
from common.transport.link_model import (
    DropReason,
    LinkBudget,
    LinkBudgetError,
    ThreadScheduler,
    ThrottledBus,
    TokenBucketLink,
    VirtualScheduler,
    hub_hook,
    link_for,
)


class VirtualClock:
    def __init__(self, t: float = 0.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def bucket(rate: float = 8000.0, burst: int = 2000, max_delay: float = 0.1) -> TokenBucketLink:
    return TokenBucketLink(
        LinkBudget(rate_bps=rate, burst_bits=burst, bits_per_round=None, max_delay_s=max_delay),
        VirtualClock(),
    )


def test_hand_worked_8kbps_burst_2000_payloads_1180() -> None:
    """8 kbit/s, bucket 2000 bits (full at start), 1180-bit payloads every 0.1 s, max wait 0.1 s.

    t=0.0: 2000 tokens -> now, 820 left.      t=0.1: 820+800=1620 -> now, 440 left.
    t=0.2: 440+800=1240 -> now, 60 left.      t=0.3: 60+800=860 < 1180: wait 320/8000=0.04.
    t=0.4: bucket empty at 0.34, 480 tokens: wait 700/8000=0.0875 -> 0.4875.
    t=0.5: 100 tokens (0.0125 s of fill): would wait 0.135 > 0.1 -> dropped, takes nothing.
    t=0.6: 900 tokens: wait 280/8000=0.035 -> 0.635.
    """
    link = bucket()
    got = [link.offer(1180, now=t) for t in (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6)]
    expected = [0.0, 0.1, 0.2, 0.34, 0.4875, None, 0.635]
    for d, want in zip(got, expected, strict=True):
        if want is None:
            assert d.dropped and d.deliver_at is None and d.reason is DropReason.QUEUE_DELAY
        else:
            assert not d.dropped and d.deliver_at == pytest.approx(want, abs=1e-12)
    assert [d.delay for d in got[3:5]] == pytest.approx([0.04, 0.0875])
    c = link.counters(now=0.6)
    assert (c.offered, c.delivered, c.dropped, c.queued) == (7, 5, 1, 1)
    assert (c.offered_bits, c.delivered_bits, c.dropped_bits, c.queued_bits) == (
        7 * 1180,
        5 * 1180,
        1180,
        1180,
    )
    assert link.counters(now=0.635).queued == 0


def test_payload_larger_than_the_bucket_never_conforms() -> None:
    link = bucket(burst=1000)
    d = link.offer(1001, now=0.0)
    assert d.dropped and d.reason is DropReason.OVERSIZE
    assert link.offer(1000, now=0.0).deliver_at == 0.0  # the drop took no tokens


def test_back_to_back_payloads_queue_fifo_at_the_rate() -> None:
    """Burst 2000, rate 1000 bit/s, five 1000-bit payloads at t=0, max wait 2.5 s:
    two leave at once, then one per second (1, 2); the fifth (3 s) is dropped."""
    link = bucket(rate=1000.0, burst=2000, max_delay=2.5)
    got = [link.offer(1000, now=0.0) for _ in range(5)]
    assert [d.deliver_at for d in got[:4]] == pytest.approx([0.0, 0.0, 1.0, 2.0])
    assert got[4].dropped
    assert link.tokens(2.0) == pytest.approx(0.0)
    assert link.tokens(3.5) == pytest.approx(1500.0)
    assert link.tokens(10.0) == 2000.0  # capped at the burst


def test_a_wait_of_exactly_max_delay_is_kept() -> None:
    for max_delay, kept in ((1.0, True), (0.999, False)):
        link = bucket(rate=1000.0, burst=1000, max_delay=max_delay)
        link.offer(1000, now=0.0)
        d = link.offer(1000, now=0.0)  # waits exactly 1000 / 1000 = 1 s
        assert d.dropped is not kept
        assert d.deliver_at == (1.0 if kept else None)


def test_per_round_budget() -> None:
    """2400 bits per round, 1180-bit payloads: two fit (2360), the third is dropped; round 1
    starts afresh; a drop takes nothing from the round."""
    link = TokenBucketLink(LinkBudget(rate_bps=None, burst_bits=None, bits_per_round=2400))
    r0 = [link.offer(1180, now=0.0, round=0) for _ in range(3)]
    assert [d.dropped for d in r0] == [False, False, True]
    assert r0[2].reason is DropReason.ROUND_BUDGET
    assert link.offer(40, now=0.0, round=0).deliver_at == 0.0  # 2360 + 40 = 2400 fits
    assert link.round_utilisation(0) == pytest.approx(1.0)
    r1 = [link.offer(1180, now=1.0, round=1) for _ in range(2)]
    assert not any(d.dropped for d in r1)
    assert link.round_utilisation(1) == pytest.approx(2360 / 2400)
    assert link.round_utilisation(7) == 0.0
    assert link.utilisation(1.0, now=1.0) is None  # no rate, no rate utilisation
    with pytest.raises(ValueError, match="round"):
        link.offer(8, now=1.0)


def test_rate_and_round_budget_together() -> None:
    """A payload dropped by the shaper takes nothing from the round budget, and vice versa."""
    link = TokenBucketLink(
        LinkBudget(rate_bps=1000.0, burst_bits=1000, bits_per_round=1500, max_delay_s=0.0)
    )
    assert not link.offer(1000, now=0.0, round=0).dropped
    assert link.offer(400, now=0.0, round=0).reason is DropReason.QUEUE_DELAY  # bucket empty
    assert not link.offer(500, now=0.5, round=0).dropped  # 500 tokens; round total 1500
    assert link.offer(100, now=5.0, round=0).reason is DropReason.ROUND_BUDGET
    assert link.tokens(5.0) == 1000.0  # the round drop took no tokens


def test_utilisation_over_a_window() -> None:
    """8 kbit/s: deliveries at 0.0, 0.1, 0.2, 0.34, 0.4875 (hand example) -> 4 in (0, 0.5]."""
    link = bucket()
    for t in (0.0, 0.1, 0.2, 0.3, 0.4):
        link.offer(1180, now=t)
    assert link.utilisation(0.5, now=0.5) == pytest.approx(4 * 1180 / (8000 * 0.5))
    assert link.utilisation(1.0, now=0.5) == pytest.approx(5 * 1180 / 8000)
    assert link.utilisation(0.2, now=0.5) == pytest.approx(2 * 1180 / 1600)  # 0.34, 0.4875: > 1
    with pytest.raises(ValueError):
        link.utilisation(0.0)


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"rate_bps": -1.0, "burst_bits": 10}, "rate_bps"),
        ({"rate_bps": 8000.0}, "burst_bits"),
        ({"rate_bps": 8000.0, "burst_bits": 0}, "burst_bits"),
        ({"bits_per_round": 2.5}, "bits_per_round"),
        ({"max_delay_s": float("nan")}, "max_delay_s"),
    ],
)
def test_bad_budgets_raise_typed_errors(kw: dict, field: str) -> None:
    with pytest.raises(LinkBudgetError, match=field) as e:
        LinkBudget(**kw)
    assert isinstance(e.value, TdeError)


# ------------------------------------------------- independent slow formulation
def tick_model(offers, rate_per_ms: int, burst: int, max_delay_ms: float):
    """Millisecond-by-millisecond token bucket, no formulas: fill `rate_per_ms` each tick,
    send the FIFO head whenever the bucket holds its size. A payload is kept if, simulating
    ahead with it appended, it would leave within max_delay_ms."""
    tokens, clock_ms, queue = burst, 0, []
    out = []

    def run_until_sent(tokens, clock_ms, queue, target_index):
        tokens, queue = tokens, list(queue)
        while True:
            while queue and tokens >= queue[0][1]:
                idx, size = queue.pop(0)
                tokens -= size
                if idx == target_index:
                    return clock_ms
            clock_ms += 1
            tokens = min(burst, tokens + rate_per_ms)

    for i, (t_ms, size) in enumerate(offers):
        while clock_ms < t_ms:  # advance real state to the arrival
            while queue and tokens >= queue[0][1]:
                tokens -= queue.pop(0)[1]
            clock_ms += 1
            tokens = min(burst, tokens + rate_per_ms)
        while queue and tokens >= queue[0][1]:
            tokens -= queue.pop(0)[1]
        if size > burst:
            out.append(None)
            continue
        leave = run_until_sent(tokens, clock_ms, [*queue, (i, size)], i)
        if leave - t_ms > max_delay_ms:
            out.append(None)
        else:
            queue.append((i, size))
            out.append(leave)
    return out


@settings(derandomize=True, deadline=None, max_examples=60)
@given(
    gaps=st.lists(st.integers(0, 300), min_size=1, max_size=25),
    sizes=st.lists(st.integers(1, 40), min_size=25, max_size=25),
    burst_units=st.integers(5, 30),
    max_delay_ms=st.integers(0, 400),
)
def test_matches_the_tick_by_tick_bucket(gaps, sizes, burst_units, max_delay_ms) -> None:
    """Sizes and the burst are multiples of 8 bits at 8 bits/ms, so every departure falls on a
    millisecond and both formulations must agree exactly."""
    times = [sum(gaps[: i + 1]) for i in range(len(gaps))]
    offers = [(t, 8 * s) for t, s in zip(times, sizes, strict=False)]
    slow = tick_model(offers, 8, 8 * burst_units, max_delay_ms + 0.5)
    link = bucket(rate=8000.0, burst=8 * burst_units, max_delay=(max_delay_ms + 0.5) / 1000)
    fast = [link.offer(size, now=t / 1000) for t, size in offers]
    for d, want in zip(fast, slow, strict=True):
        if want is None:
            assert d.dropped
        else:
            assert d.deliver_at == pytest.approx(want / 1000, abs=1e-9)
    # the accounts balance at every time
    for now in (0.0, times[-1] / 1000, times[-1] / 1000 + 1.0):
        c = link.counters(now=now)
        assert c.offered_bits == c.delivered_bits + c.dropped_bits + c.queued_bits
        assert c.offered == c.delivered + c.dropped + c.queued
    assert link.counters(now=times[-1] / 1000 + 1.0).queued == 0  # max wait < 1 s


# ---------------------------------------------------------------- on the bus
def test_throttled_bus_delays_and_drops_in_virtual_time() -> None:
    hub = InMemoryHub()
    actor = hub.bus("actor")
    inbox = actor.subscribe("**")
    clock = VirtualClock()
    sched = VirtualScheduler()
    link = TokenBucketLink(LinkBudget(rate_bps=8000.0, burst_bits=2000, max_delay_s=0.1), clock)
    sensor = ThrottledBus(hub.bus("s1"), {"s/*": link}, clock, scheduler=sched)
    payload = bytes(147)  # 1176 bits: 2000 -> 824 -> 448 -> 72; at 0.3 s 872 < 1176 tokens
    for t in (0.0, 0.1, 0.2, 0.3):
        clock.t = t
        sensor.publish("s/1", payload)
        sched.run_due(t)
    assert [m.key for m in inbox.drain()] == ["s/1"] * 3  # the fourth is held
    sensor.publish("p", b"x")  # no link: passes at once
    assert [m.key for m in inbox.drain()] == ["p"]
    clock.t = 0.35
    assert sched.run_due(0.35) == 1
    assert len(inbox.drain()) == 1
    assert [d.deliver_at for _, d in sensor.decisions][3] == pytest.approx(
        0.3 + (1176 - 872) / 8000
    )
    c = link.counters(now=0.35)
    assert (c.offered, c.delivered, c.dropped, c.queued) == (4, 4, 0, 0)
    sensor.close()
    assert sensor.inner.closed


def test_throttled_bus_real_time_scheduler_delivers_late() -> None:
    hub = InMemoryHub()
    inbox = hub.bus("actor").subscribe("s/*")
    link = TokenBucketLink(LinkBudget(rate_bps=10_000.0, burst_bits=800, max_delay_s=1.0))
    sensor = ThrottledBus(hub.bus("s1"), {"s/1": link}, time.monotonic)
    try:
        t0 = time.monotonic()
        sensor.publish("s/1", bytes(100))  # 800 bits: the whole bucket, at once
        sensor.publish("s/1", bytes(100))  # waits 800 / 10000 = 0.08 s
        assert len(inbox) == 1
        assert sensor.flush(2.0)
        assert len(inbox) == 2
        assert time.monotonic() - t0 >= 0.075
    finally:
        sensor.close()


def test_thread_scheduler_close_cancels_and_counts_failures() -> None:
    sched = ThreadScheduler()
    ran = []
    sched.schedule(time.monotonic(), lambda: 1 / 0)
    sched.schedule(time.monotonic(), lambda: ran.append(1))
    sched.schedule(time.monotonic() + 60, lambda: ran.append(2))
    deadline = time.monotonic() + 2
    while not ran and time.monotonic() < deadline:
        time.sleep(0.005)
    assert ran == [1] and sched.failed == 1
    assert sched.close() == 1
    with pytest.raises(RuntimeError):
        sched.schedule(0.0, lambda: None)


def test_hub_hook_drops_what_exceeds_the_round_budget() -> None:
    hub = InMemoryHub()
    inbox = hub.bus("actor").subscribe("s/*")
    links = {f"s/{i}": TokenBucketLink(LinkBudget(bits_per_round=800)) for i in (1, 2)}
    rnd = {"t": 0}
    hub.hooks.append(hub_hook(links, VirtualClock(), lambda: rnd["t"]))
    s1, s2 = hub.bus("s1"), hub.bus("s2")
    s1.publish("s/1", bytes(100))
    s1.publish("s/1", bytes(1))  # round 0 of link s/1 is spent
    s2.publish("s/2", bytes(100))  # another link, its own budget
    rnd["t"] = 1
    s1.publish("s/1", bytes(100))
    got = [(m.key, len(m.payload)) for m in inbox.drain()]
    assert got == [("s/1", 100), ("s/2", 100), ("s/1", 100)]
    assert links["s/1"].counters(now=0.0).dropped == 1


def test_link_lookup_prefers_exact_keys() -> None:
    a, b = bucket(), bucket()
    links = {"s/*": a, "s/2": b}
    assert link_for(links, "s/2") is b
    assert link_for(links, "s/3") is a
    assert link_for(links, "p") is None

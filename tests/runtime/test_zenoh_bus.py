"""The Zenoh bus on real sessions in one process: conformance, flush, wire bytes, membership.

Every session listens on a free loopback port with explicit endpoints (no
multicast). Routers, child processes and the TCP relay are in
test_zenoh_router_config.py, config files in test_zenoh_config.py.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time

import pytest

from common.transport.bus import Bus
from common.transport.conformance import BusConformance, closing_all, collect, wait_for
from common.transport.link_model import LinkBudget, ThrottledBus, TokenBucketLink
from common.transport.tcp_relay import TcpRelay
from common.transport.zenoh.bus import ZenohBus, ZenohBusError, framing_bytes
from common.transport.zenoh.config import ZenohSettings, make_config
from common.transport.zenoh.endpoints import free_tcp_port, tcp_endpoint

zenoh_sessions = pytest.mark.zenoh


def open_bus(
    name: str,
    *,
    connect: tuple[str, ...] = (),
    listen: bool = True,
    settings: ZenohSettings | None = None,
    **kw,
) -> tuple[ZenohBus, int]:
    """A peer (and the port it listens on, 0 if none); retried if the free port got taken."""
    base = settings or ZenohSettings()
    for attempt in range(5):
        port = free_tcp_port() if listen else 0
        s = dataclasses.replace(
            base, listen=(tcp_endpoint(port),) if listen else (), connect=connect
        )
        try:
            return ZenohBus(make_config(s), name=name, **kw), port
        except ZenohBusError:
            if attempt == 4:
                raise
    raise AssertionError("unreachable")


@contextlib.contextmanager
def mesh(n: int, **kw):
    """n fully connected peers: bus i listens on its own port and dials every earlier one."""
    buses: list[ZenohBus] = []
    ports: list[int] = []
    with closing_all(buses):
        for i in range(n):
            bus, port = open_bus(f"n{i}", connect=tuple(tcp_endpoint(p) for p in ports), **kw)
            buses.append(bus)
            ports.append(port)
        assert wait_for(lambda: all(len(b.peers()) == n - 1 for b in buses))
        yield buses


@zenoh_sessions
class TestZenohBus(BusConformance):
    """The conformance suite with several sessions in one process."""

    def buses(self, n: int):
        @contextlib.contextmanager
        def cm():
            with mesh(n) as buses:
                self._current: list[Bus] = list(buses)
                yield buses

        return cm()

    def settle(self) -> None:
        # A completed flush from a bus means what it declared before (subscribers) reached
        # every other bus: declarations leave on a priority at least as high as the query's.
        for bus in self._current:
            assert bus.flush(2.0)


# ------------------------------------------------------------------ flush
@zenoh_sessions
def test_flush_waits_for_queued_data_that_close_would_discard() -> None:
    """A slow link (relay reading 100 kB/s), 300 kB sent with BLOCK: zenoh still holds data
    when the puts return. A bare close() loses it; flush() returns only once all arrived."""
    n, size = 300, 1000
    received = {}
    for use_flush in (False, True):
        rx, port = open_bus("rx")
        inbox = rx.subscribe("s/*", capacity=n)
        with TcpRelay(("127.0.0.1", port), rate_bytes_per_s=100_000) as relay:
            tx, _ = open_bus(
                "tx",
                connect=(tcp_endpoint(relay.port) + "#so_sndbuf=8192",),
                listen=False,
                congestion="block",
                close_flush_s=0.0,
            )
            assert wait_for(lambda tx=tx: tx.flush(2.0) and "rx" in tx.last_flush_acks)
            for _ in range(n):
                tx.publish("s/1", bytes(size))
            if use_flush:
                assert tx.flush(10.0)
                assert tx.last_flush_acks == {"rx", "tx"}
                assert len(inbox) == n  # all delivered before flush returned
            tx.close()
            time.sleep(0.5)
            received[use_flush] = len(inbox)
        rx.close()
    assert received[True] == n
    assert received[False] < n, "a bare close() lost nothing: this test would show nothing"


@zenoh_sessions
def test_flush_on_the_subscriber_makes_its_subscription_known() -> None:
    """subscribe(), flush() on the subscribing bus, then the very first put is routed to it."""
    with mesh(2) as (a, b):
        for i in range(20):
            inbox = b.subscribe(f"k/{i}")
            assert b.flush(2.0) and b.last_flush_acks == {"n0", "n1"}
            a.publish(f"k/{i}", b"first")
            assert [m.payload for m in collect(inbox, 1, timeout=2.0)] == [b"first"], i


@zenoh_sessions
def test_flush_reports_a_timeout_on_a_slow_path() -> None:
    """Through a relay adding 0.4 s each way, flush(0.2) is False in ~0.2 s, flush(3) True."""
    rx, port = open_bus("rx")
    with TcpRelay(("127.0.0.1", port), delay_s=0.4) as relay:
        tx, _ = open_bus("tx", connect=(tcp_endpoint(relay.port),), listen=False)
        tx.close_flush_s = 0.0
        try:
            assert wait_for(lambda: tx.flush(3.0) and "rx" in tx.last_flush_acks, timeout=10)
            tx.publish("s/1", b"x")
            t0 = time.monotonic()
            assert not tx.flush(0.2)
            assert time.monotonic() - t0 < 0.6
            assert tx.flush(3.0) and tx.last_flush_acks == {"rx", "tx"}
        finally:
            tx.close()
    rx.close()


# ------------------------------------------------------------- wire bytes
def measure_framing(key: str, size: int, settings: ZenohSettings | None = None, n: int = 40):
    """Bytes inside TCP per message beyond the payload, counted by a relay between two peers."""
    rx, port = open_bus("rx", settings=settings)
    inbox = rx.subscribe("s/*", capacity=n)
    try:
        with TcpRelay(("127.0.0.1", port)) as relay:
            tx, _ = open_bus(
                "tx", connect=(tcp_endpoint(relay.port),), listen=False, settings=settings
            )
            try:
                assert wait_for(lambda: tx.flush(1.0) and "rx" in tx.last_flush_acks)
                before = relay.wait_idle(0.1)
                got = 0
                for _ in range(n):
                    tx.publish(key, bytes(size))
                    # one message per batch, the worst case: wait for each to arrive
                    # before the next is sent, so a loaded machine cannot batch them
                    got += len(collect(inbox, 1))
                after = relay.wait_idle(0.1)
                assert got == n
                sent = tx.sent_framing_bytes[key]
            finally:
                tx.close()
    finally:
        rx.close()
    return (after.up - before.up) / n - size, sent / n


@zenoh_sessions
def test_wire_overhead_of_a_sensor_payload_meets_the_16_byte_target() -> None:
    """160 B on "s/1": measured 15 B of framing (zenoh 1.10.2, TCP, 32-bit SNs)."""
    overhead, estimate = measure_framing("s/1", 160)
    print(f"\nzenoh framing for 160 B on 's/1': {overhead:.2f} B/message (bound {estimate:.0f})")
    assert overhead <= 16.0
    assert estimate == framing_bytes("s/1", 160) == 16
    # zenoh maps the key prefix: one byte under the bound (+ a keep-alive, at most)
    assert estimate - 1 <= overhead <= estimate + 0.25


@zenoh_sessions
def test_shorter_sequence_numbers_save_two_bytes() -> None:
    # keep-alives only ever add bytes, and a loaded machine that stalls a round trip past
    # the keep-alive period adds one (up to ~1 B per message, measured): the least of
    # five measurements of each is the framing itself (three of the 32-bit runs in a row
    # measured 16 B, not 15, once, on a machine running two experiments besides). The
    # two kinds alternate, so a loaded spell falls on both.
    runs32, runs16 = [], []
    for _ in range(5):
        runs32.append(measure_framing("s/1", 160))
        runs16.append(measure_framing("s/1", 160, ZenohSettings(sn_resolution="16bit")))
    overhead32 = min(r[0] for r in runs32)
    overhead16, est16 = min(r[0] for r in runs16), runs16[0][1]
    assert est16 == framing_bytes("s/1", 160, sn_resolution="16bit") == 14
    # 2 B less per message
    assert overhead32 - overhead16 == pytest.approx(2.0, abs=0.75)


# --------------------------------------------------------- membership etc.
@zenoh_sessions
def test_liveliness_sees_own_and_remote_tokens_and_undeclared_on_close() -> None:
    with mesh(2) as (a, b):
        a.declare_token("l/a")
        b.declare_token("l/s/1")
        assert wait_for(lambda: a.alive("l/**") == {"l/a", "l/s/1"} == b.alive("l/**"))
        assert a.alive("l/s/*") == {"l/s/1"}
        b.close()
        assert wait_for(lambda: a.alive("l/**") == {"l/a"})


@zenoh_sessions
def test_same_token_key_held_twice_stays_alive_until_both_leave() -> None:
    with mesh(3) as (a, b, c):
        b.declare_token("l/s/1")
        c.declare_token("l/s/1")
        assert wait_for(lambda: a.alive("l/s/*") == {"l/s/1"})
        b.close()
        time.sleep(0.2)
        assert a.alive("l/s/*") == {"l/s/1"}
        c.close()
        assert wait_for(lambda: a.alive("l/s/*") == set())


@zenoh_sessions
def test_bad_key_expressions_raise_typed_errors() -> None:
    with mesh(1) as (a,):
        for bad in ("a//b", "", "a/**/**"):
            with pytest.raises(ZenohBusError, match="key expression"):
                a.subscribe(bad)
        with pytest.raises(ZenohBusError, match="put on"):
            a.publish("s/*", b"x")  # a wildcard is not a key to publish on


@zenoh_sessions
def test_port_in_use_is_a_typed_error() -> None:
    bus, port = open_bus("first")
    try:
        with pytest.raises(ZenohBusError, match="second"):
            ZenohBus(make_config(ZenohSettings(listen=(tcp_endpoint(port),))), name="second")
    finally:
        bus.close()


@zenoh_sessions
def test_close_is_idempotent_and_counts_sent_bytes() -> None:
    with mesh(1) as (a,):
        a.publish("s/1", bytes(160))
        a.publish("s/1", bytes(10))
        assert a.sent_messages["s/1"] == 2 and a.sent_payload_bytes["s/1"] == 170
        assert a.sent_framing_bytes["s/1"] == framing_bytes("s/1", 160) + framing_bytes("s/1", 10)
        a.close()
        a.close()
        assert a.closed
        with pytest.raises(RuntimeError):
            a.subscribe("x")


@zenoh_sessions
def test_throttled_zenoh_bus_delays_in_real_time() -> None:
    """The link model on the Zenoh runtime (sessions with the link-budget settings: no shared
    memory, one small batch per queue): the second payload waits for tokens (~0.1 s)."""
    with mesh(2, settings=ZenohSettings().for_link_budget()) as (actor, sensor_bus):
        inbox = actor.subscribe("s/*")
        assert sensor_bus.flush(2.0)
        link = TokenBucketLink(LinkBudget(rate_bps=8000.0, burst_bits=1280, max_delay_s=0.5))
        sensor = ThrottledBus(sensor_bus, {"s/1": link}, time.monotonic)
        t0 = time.monotonic()
        sensor.publish("s/1", bytes(160))  # 1280 bits: the whole bucket, at once
        sensor.publish("s/1", bytes(100))  # waits 800 / 8000 = 0.1 s
        sensor.publish("s/1", bytes(100))  # 0.1 s after that (0.2 s): kept (< 0.5 s)
        got = collect(inbox, 3, timeout=3.0)
        assert [len(m.payload) for m in got] == [160, 100, 100]
        assert time.monotonic() - t0 >= 0.19
        assert link.counters().delivered_bits == 8 * 360
        sensor.close()



# ------------------------------------------------------------------ listen port 0
@zenoh_sessions
def test_a_bus_on_port_0_reports_the_port_it_bound_and_can_be_dialled() -> None:
    config = make_config(ZenohSettings(listen=("tcp/127.0.0.1:0",)))
    config.insert_json5("adminspace/enabled", "true")
    buses: list[ZenohBus] = []
    with closing_all(buses):
        buses.append(ZenohBus(config, name="a"))
        (locator,) = buses[0].listening_locators()
        host, port = locator.removeprefix("tcp/").rsplit(":", 1)
        assert host == "127.0.0.1" and 0 < int(port) <= 65535
        buses.append(ZenohBus(make_config(ZenohSettings(connect=(locator,))), name="b"))
        assert wait_for(lambda: buses[0].peers() == {buses[1].zid})


@zenoh_sessions
def test_without_the_admin_space_the_bound_port_is_a_typed_error() -> None:
    bus = ZenohBus(make_config(ZenohSettings(listen=("tcp/127.0.0.1:0",))), name="a")
    with closing_all([bus]), pytest.raises(ZenohBusError, match="no locators"):
        bus.listening_locators(timeout=0.5)

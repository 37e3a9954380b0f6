"""Zenoh routers, bus sessions in child processes and the TCP relay.

Every session listens on a free loopback port with explicit endpoints (no
multicast); nothing forks after a session exists (children via subprocess). The bus
on sessions in one process (conformance, flush, wire bytes) is in test_zenoh_bus.py,
the config builder in test_zenoh_config.py.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from common.transport.conformance import closing_all, collect, wait_for
from common.transport.tcp_relay import TcpRelay
from common.transport.zenoh.bus import ZenohBus, ZenohBusError, run_router
from common.transport.zenoh.config import ZenohSettings, make_config
from common.transport.zenoh.endpoints import free_tcp_port, tcp_endpoint
from tests.runtime.test_zenoh_bus import open_bus

ROOT = Path(__file__).resolve().parents[2]
zenoh_sessions = pytest.mark.zenoh


# ---------------------------------------------------------------- router
@zenoh_sessions
def test_clients_meet_through_a_router_run_from_python() -> None:
    """deploy/router.json5 (router mode from Python) on a free port; two clients reach each
    other only through it: messages, tokens and flush. (Zenoh 1.10 routers do not forward
    between two *peers* that cannot reach each other: nodes behind a router are clients.)"""
    port = free_tcp_port()
    config = make_config(
        ZenohSettings(listen=(tcp_endpoint(port),)), path=ROOT / "deploy" / "router.json5"
    )
    stop = threading.Event()
    router = threading.Thread(target=run_router, args=(config, stop), daemon=True)
    router.start()
    assert wait_for(lambda: _accepts(port))
    buses: list[ZenohBus] = []
    try:
        with closing_all(buses):
            for name in ("actor", "s1"):
                s = ZenohSettings(mode="client", listen=(), connect=(tcp_endpoint(port),))
                buses.append(ZenohBus(make_config(s), name=name))
            actor, s1 = buses
            inbox = actor.subscribe("s/*")
            s1.declare_token("l/s/1")
            assert wait_for(lambda: actor.alive("l/s/*") == {"l/s/1"})
            assert wait_for(lambda: s1.flush(1.0) and "actor" in s1.last_flush_acks)
            s1.publish("s/1", b"hello")
            assert [m.payload for m in collect(inbox, 1)] == [b"hello"]
            assert s1.peers() == actor.peers()  # both see only the router
    finally:
        stop.set()
        router.join(timeout=5)
    assert not router.is_alive()


@zenoh_sessions
def test_router_command_serves_until_sigterm() -> None:
    port = free_tcp_port()
    cmd = [sys.executable, "-m", "common.transport.zenoh.bus", "deploy/router.json5"]
    router = subprocess.Popen(
        [*cmd, "--listen", tcp_endpoint(port)], cwd=ROOT, stderr=subprocess.PIPE
    )
    try:
        assert wait_for(lambda: _accepts(port), timeout=20), why(router)
        s = ZenohSettings(mode="client", connect=(tcp_endpoint(port),), connect_timeout_ms=5000)
        with ZenohBus(make_config(s), name="c") as client:
            assert len(client.peers()) == 1
        router.send_signal(signal.SIGTERM)
        assert router.wait(timeout=10) == 0
        first = router.stderr.readline().decode()
        # the router says where it listens
        assert first.startswith("router: router mode, zid ") and first.rstrip().endswith(
            f"listening on {tcp_endpoint(port)}"), first
    finally:
        if router.poll() is None:
            router.kill()
        router.wait(timeout=10)


def test_router_command_refuses_a_malformed_listen_flag() -> None:
    out = subprocess.run([sys.executable, "-m", "common.transport.zenoh.bus", "deploy/router.json5",
                          "--listen", "tcp/127.0.0.1"], cwd=ROOT, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 2 and "not tcp/HOST:PORT" in out.stderr
    assert "Traceback" not in out.stderr


def _accepts(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


@zenoh_sessions
def test_client_started_before_its_router_waits_for_it() -> None:
    """A client gives up at once without a router; with connect_timeout_ms it waits for it."""
    port = free_tcp_port()
    with pytest.raises(ZenohBusError, match="early"):
        ZenohBus(
            make_config(ZenohSettings(mode="client", connect=(tcp_endpoint(port),))), name="early"
        )
    stop = threading.Event()
    config = make_config(ZenohSettings(mode="router", listen=(tcp_endpoint(port),)))
    router = threading.Timer(0.3, run_router, args=(config, stop))
    router.start()
    t0 = time.monotonic()
    settings = ZenohSettings(mode="client", connect=(tcp_endpoint(port),), connect_timeout_ms=5000)
    try:
        client = ZenohBus(make_config(settings), name="patient")
        assert time.monotonic() - t0 >= 0.25 and len(client.peers()) == 1
        client.close()
    finally:
        stop.set()
        router.join(timeout=5)


# -------------------------------------------------------------- processes
CHILD = textwrap.dedent(
    """
    import sys
    from common.transport.zenoh.bus import ZenohBus
    from common.transport.zenoh.config import ZenohSettings, make_config
    settings = ZenohSettings(connect=(sys.argv[1],), lease_ms=1000)
    bus = ZenohBus(make_config(settings), name="child")
    plans = bus.subscribe("p")
    bus.declare_token("l/s/7")
    while True:
        m = plans.get(timeout=0.1)
        if m is not None and m.payload == b"bye":
            break
        if m is not None:
            bus.publish("s/7", m.payload[::-1])
    bus.close()
    """
)


def spawn(code: str, *args: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen(
        [sys.executable, "-c", code, *args],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def why(child: subprocess.Popen) -> str:
    """What a child that should be running says about itself (for assertion messages)."""
    if child.poll() is None:
        return "child still running"
    return f"child exited {child.returncode}: {child.stderr.read().decode()[-2000:]}"


def echo_round_trip(actor: ZenohBus, inbox, payload: bytes, timeout: float = 5.0) -> bool:
    """Publish a plan until its reversed echo comes back (the child's subscription may lag)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        actor.publish("p", payload)
        m = inbox.get(timeout=0.1)
        while m is not None:
            if m.payload == payload[::-1]:
                return True
            m = inbox.get(timeout=0.01)
    return False


@zenoh_sessions
def test_two_processes_exchange_and_membership_follows_kill_freeze_rejoin() -> None:
    actor, port = open_bus("actor")
    inbox = actor.subscribe("s/*")
    child = spawn(CHILD, tcp_endpoint(port))
    try:
        assert wait_for(lambda: actor.alive("l/s/*") == {"l/s/7"}, timeout=20), why(child)
        assert echo_round_trip(actor, inbox, b"plan-1")
        # frozen: gone after the child's 1 s lease, not before ~0.5 s
        child.send_signal(signal.SIGSTOP)
        t0 = time.monotonic()
        assert wait_for(lambda: not actor.alive("l/s/*"), timeout=5)
        frozen_s = time.monotonic() - t0
        assert 0.4 < frozen_s < 3.0
        # thawed: it reconnects and is a member again, and talks again
        child.send_signal(signal.SIGCONT)
        assert wait_for(lambda: actor.alive("l/s/*") == {"l/s/7"}, timeout=10)
        assert echo_round_trip(actor, inbox, b"plan-2")
        # killed: seen within milliseconds, well before any lease
        child.kill()
        t0 = time.monotonic()
        assert wait_for(lambda: not actor.alive("l/s/*"), timeout=5)
        assert time.monotonic() - t0 < 0.5
        print(
            f"\nfrozen peer dropped after {frozen_s:.2f} s; SIGKILL after "
            f"{time.monotonic() - t0:.3f} s"
        )
    finally:
        if child.poll() is None:
            child.send_signal(signal.SIGCONT)
            child.kill()
        child.wait(timeout=10)
        actor.close()


@zenoh_sessions
def test_a_bus_left_open_is_closed_at_exit_without_hanging() -> None:
    """A child that never closes its bus (subscriber, token) exits at once, its last message
    delivered and its token gone; another child leaves when told to."""
    forgetful = textwrap.dedent(
        """
        import sys
        from common.transport.zenoh.bus import ZenohBus
        from common.transport.zenoh.config import ZenohSettings, make_config
        bus = ZenohBus(make_config(ZenohSettings(connect=(sys.argv[1],))), name="forgetful")
        bus.subscribe("p")
        bus.declare_token("l/s/9")
        bus.publish("s/9", b"last words")
        print("done", flush=True)
        """
    )
    actor, port = open_bus("actor")
    inbox = actor.subscribe("s/*")
    children = [spawn(CHILD, tcp_endpoint(port)), spawn(forgetful, tcp_endpoint(port))]
    try:
        assert wait_for(lambda: actor.alive("l/s/*") >= {"l/s/7"}, timeout=20), why(children[0])
        assert children[1].wait(timeout=20) == 0  # never hangs at exit
        actor.publish("p", b"bye")
        assert children[0].wait(timeout=20) == 0
        assert wait_for(lambda: not actor.alive("l/s/*"))
        got = {m.key: m.payload for m in inbox.drain()}
        assert got.get("s/9") == b"last words"  # closed (and flushed) by the exit hook
    finally:
        for c in children:
            if c.poll() is None:
                c.kill()
            c.wait(timeout=10)
        actor.close()


# ----------------------------------------------------------------- relay
@contextlib.contextmanager
def echo_server():
    """A loopback TCP echo server (one thread per connection)."""
    srv = socket.create_server(("127.0.0.1", 0))
    srv.settimeout(0.1)
    stop = threading.Event()

    def serve_one(conn: socket.socket) -> None:
        with conn:
            while data := conn.recv(65536):
                conn.sendall(data)

    def accept() -> None:
        while not stop.is_set():
            with contextlib.suppress(TimeoutError, OSError):
                conn, _ = srv.accept()
                threading.Thread(target=serve_one, args=(conn,), daemon=True).start()

    t = threading.Thread(target=accept, daemon=True)
    t.start()
    try:
        yield srv.getsockname()[1]
    finally:
        stop.set()
        t.join(timeout=2)
        srv.close()


def recv_exactly(s: socket.socket, n: int) -> bytes:
    buf = b""
    while len(buf) < n:
        chunk = s.recv(n - len(buf))
        assert chunk, "connection closed early"
        buf += chunk
    return buf


def test_relay_counts_each_way_and_adds_a_fixed_delay() -> None:
    with echo_server() as port:
        for delay in (0.0, 0.1):
            with (
                TcpRelay(("127.0.0.1", port), delay_s=delay) as relay,
                socket.create_connection(("127.0.0.1", relay.port), timeout=5) as c,
            ):
                t0 = time.monotonic()
                c.sendall(b"x" * 1000)
                assert recv_exactly(c, 1000) == b"x" * 1000
                rtt = time.monotonic() - t0
                c.sendall(b"y" * 23)
                assert recv_exactly(c, 23) == b"y" * 23
                counts = relay.wait_idle(0.05)
                assert (counts.up, counts.down, counts.connections) == (1023, 1023, 1)
                assert 2 * delay <= rtt < 2 * delay + 0.3  # the delay applies each way
        assert not [t for t in relay._threads if t.is_alive()]  # stop() joined everything


def test_relay_rate_limit_paces_the_reader() -> None:
    with (
        echo_server() as port,
        TcpRelay(("127.0.0.1", port), rate_bytes_per_s=100_000) as relay,
        socket.create_connection(("127.0.0.1", relay.port), timeout=5) as c,
    ):
        t0 = time.monotonic()
        c.sendall(bytes(20_000))
        recv_exactly(c, 20_000)
        assert time.monotonic() - t0 >= 0.18  # 20 kB at 100 kB/s, each way paced

"""Zenoh routers, bus sessions in child processes, config files and the TCP relay.

Every session listens on a free loopback port with explicit endpoints (no
multicast); nothing forks after a session exists (children via subprocess). The bus
on sessions in one process (conformance, flush, wire bytes) is in test_zenoh_bus.py.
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
from bus_conformance import closing_all, collect, wait_for
from runtime.test_zenoh_bus import open_bus

from common.errors import TdeError
from common.tcp_relay import TcpRelay
from common.zenoh_bus import ZenohBus, ZenohBusError, run_router
from common.zenoh_config import (
    ZenohConfigError,
    ZenohSettings,
    check_endpoint,
    free_tcp_port,
    get,
    make_config,
    tcp_endpoint,
)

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
    cmd = [sys.executable, "-m", "common.zenoh_bus", "deploy/router.json5"]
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
    finally:
        if router.poll() is None:
            router.kill()
        router.wait(timeout=10)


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
    from common.zenoh_bus import ZenohBus
    from common.zenoh_config import ZenohSettings, make_config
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
        from common.zenoh_bus import ZenohBus
        from common.zenoh_config import ZenohSettings, make_config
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


# ---------------------------------------------------------------- config
def test_deploy_files_load_with_explicit_endpoints_and_no_multicast() -> None:
    for name, mode in (("actor", "peer"), ("sensor", "peer"), ("router", "router")):
        c = make_config(path=ROOT / "deploy" / f"{name}.json5")
        assert get(c, "mode") == mode
        assert get(c, "scouting/multicast/enabled") is False
        assert get(c, "transport/link/tx/lease") == 1000
        assert get(c, "connect/retry")["period_init_ms"] == 100
        assert get(c, "listen/endpoints") or get(c, "connect/endpoints")
    assert (
        get(make_config(path=ROOT / "deploy" / "sensor.json5"), "scouting/gossip/enabled") is False
    )


def test_config_layers_file_over_house_defaults_under_settings_and_extra(tmp_path) -> None:
    f = tmp_path / "node.json5"
    f.write_text(
        '// a node\n{ mode: "client", scouting: { multicast: { enabled: true } },'
        " transport: { link: { tx: { lease: 5000 } } } }"
    )
    c = make_config(path=f)
    assert get(c, "mode") == "client"
    assert get(c, "scouting/multicast/enabled") is True  # the file wins over the house default
    assert get(c, "connect/retry")["period_max_ms"] == 200  # unset in the file: house default
    assert get(c, "transport/link/tx/lease") == 5000
    c = make_config(ZenohSettings(lease_ms=700, mode="peer"), path=f)
    assert (get(c, "transport/link/tx/lease"), get(c, "mode")) == (700, "peer")
    c = make_config(ZenohSettings(lease_ms=700), path=f, extra={"transport/link/tx/lease": 900})
    assert get(c, "transport/link/tx/lease") == 900
    assert get(make_config(), "scouting/multicast/enabled") is False
    assert get(make_config(), "id") != get(make_config(), "id")  # a fresh unique id each time
    assert get(make_config(ZenohSettings(node_id="a1b2")), "id") == "a1b2"


def test_link_budget_settings_name_the_right_zenoh_keys() -> None:
    keys = ZenohSettings().for_link_budget(batch_size=1024, queue_size=1, sndbuf=4096).as_keys()
    assert keys["transport/shared_memory/enabled"] is False
    assert keys["transport/link/tx/batch_size"] == 1024
    assert keys["transport/link/tx/queue/size/data"] == 1
    assert keys["transport/link/tcp/so_sndbuf"] == 4096
    c = make_config(ZenohSettings().for_link_budget())
    assert get(c, "transport/link/tx/queue/size")["background"] == 1


@pytest.mark.parametrize(
    ("make", "needle"),
    [
        (lambda p: make_config(path=p / "missing.json5"), "missing.json5"),
        (lambda p: make_config(path=_write(p, "{ mode: peer }")), "bad.json5"),
        (lambda p: make_config(path=_write(p, "{ bogus: 1 }")), "bogus"),
        (lambda p: make_config(extra={"transport/link/tx/lease": "soon"}), "lease"),
        (lambda p: make_config(extra={"no/such/key": 1}), "no/such/key"),
        (lambda p: ZenohSettings(mode="bogus"), "mode"),
        (lambda p: ZenohSettings(node_id="0ab"), "node_id"),
        (lambda p: ZenohSettings(lease_ms=0), "lease_ms"),
        (lambda p: ZenohSettings(connect="tcp/1.2.3.4:5"), "connect"),
        (lambda p: ZenohSettings(sn_resolution="12bit"), "sn_resolution"),
        (lambda p: ZenohSettings(connect=("tcp/127.0.0.1",)), "not tcp/HOST:PORT"),
        (lambda p: ZenohSettings(connect=("tcp/127.0.0.1:99999",)), "port 0-65535"),
        (lambda p: ZenohSettings(listen=("udp/:7447",)), "not udp/HOST:PORT"),
        (lambda p: make_config(ZenohSettings(connect=("garbage",))),
         r"'connect/endpoints' = \['garbage'\]: Endpoints must be of the form <protocol>"),
    ],
)
def test_bad_configs_raise_typed_errors_naming_the_culprit(tmp_path, make, needle) -> None:
    with pytest.raises(ZenohConfigError, match=needle) as e:
        make(tmp_path)
    assert isinstance(e.value, TdeError)
    assert " at /" not in str(e.value)  # no Rust source locations in messages
    assert "Json5Err" not in str(e.value) and "location:" not in str(e.value)


@pytest.mark.parametrize("endpoint", ["tcp/192.168.1.10:7447", "tcp/0.0.0.0:0", "tcp/[::1]:7447",
                                      "tls/actor.example:7448", "udp/10.0.0.1:7447#iface=eth0",
                                      "tcp/host:7447?prio=1", "unixsock-stream//tmp/z.sock"])
def test_well_formed_endpoints_pass_the_check(endpoint) -> None:
    assert check_endpoint(endpoint) == endpoint
    ZenohSettings(connect=(endpoint,), listen=(endpoint,))


def _write(directory: Path, text: str) -> Path:
    p = directory / "bad.json5"
    p.write_text(text)
    return p


def test_free_tcp_port_is_bindable() -> None:
    port = free_tcp_port()
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))
    assert tcp_endpoint(port) == f"tcp/127.0.0.1:{port}"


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


def test_a_missing_certificate_file_is_named_before_any_dialling(tmp_path) -> None:
    ca = tmp_path / "ca.crt"
    ca.write_text("not checked here, only that it exists")
    extra = {"transport/link/tls/root_ca_certificate": str(ca),
             "transport/link/tls/connect_certificate": str(tmp_path / "sensor.crt")}
    with pytest.raises(ZenohConfigError,
                       match=r"tls/connect_certificate: no such file .*sensor\.crt"):
        make_config(extra=extra)
    make_config(extra={"transport/link/tls/root_ca_certificate": str(ca)})  # present: fine

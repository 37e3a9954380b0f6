"""The TLS probe (common/transport/zenoh/tls_probe.py) against real zenoh tls/ listeners.

Each mistake zenoh retries in silence is made once, with the shipped security configs
and a throwaway PKI (tests/deploy/conftest.py), and the probe must name
it: the wrong CA, a name the certificate does not carry, a client certificate the Actor
does not trust, no client certificate, a tcp/ listener, nothing listening. The right
files must pass. Then a ``tde sensor`` process with the wrong CA must say why in its log.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from common.transport.zenoh.bus import ZenohBus
from common.transport.zenoh.config import make_config
from common.transport.zenoh.endpoints import free_tcp_port
from common.transport.zenoh.tls_probe import diagnose_connect, probe_tls, tls_settings
from tests.deploy.test_security import LOOPBACK, ROOT, SECURITY, listener, tls_files

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(120)]


def settings(pki: Path, cert: str = "sensor-1", ca: str = "ca", **extra) -> dict:
    """The probe's settings of the shipped Sensor config with ``cert``'s identity."""
    keys = {**tls_files(pki, cert, ca), **{f"transport/link/tls/{k}": v for k, v in extra.items()}}
    return tls_settings(make_config(path=SECURITY / "sensor.json5", extra=keys))


@pytest.fixture(scope="module")
def actor(pki: Path):
    bus, port = listener(pki, "actor", "actor")  # certificate SAN IP:127.0.0.1 only
    yield port
    bus.close()


def test_the_shipped_sensor_files_pass(pki: Path, actor: int) -> None:
    r = probe_tls(f"tls/{LOOPBACK}:{actor}", settings(pki))
    assert r.ok, r.reason


@pytest.mark.parametrize(
    ("host", "kw", "needles"),
    [
        (LOOPBACK, {"ca": "rogue"}, ["not trusted by root_ca_certificate", "rogue.crt"]),
        ("localhost", {}, ["does not name 'localhost'", "subjectAltName"]),
        (LOOPBACK, {"cert": "rogue"}, ["refused our certificate", "rogue.crt"]),
        (LOOPBACK, {"enable_mtls": False}, ["requires a client certificate", "enable_mtls"]),
    ],
    ids=["other-ca", "name-not-in-san", "client-cert-not-from-the-ca", "no-client-cert"],
)
def test_each_silent_tls_mistake_is_named(pki: Path, actor: int, host, kw, needles) -> None:
    r = probe_tls(f"tls/{host}:{actor}", settings(pki, **kw))
    assert not r.ok
    for needle in needles:
        assert needle in r.reason, r.reason


def test_a_tcp_listener_and_a_closed_port_are_told_apart(pki: Path) -> None:
    port = free_tcp_port()
    plain = ZenohBus(make_config(extra={"mode": "peer",
                                        "listen/endpoints": [f"tcp/{LOOPBACK}:{port}"]}),
                     name="plain")
    try:
        r = probe_tls(f"tls/{LOOPBACK}:{port}", settings(pki), timeout_s=1.0)
        assert not r.ok and "may not speak TLS on this port" in r.reason, r.reason
    finally:
        plain.close()
    closed = probe_tls(f"tls/{LOOPBACK}:{free_tcp_port()}", settings(pki))
    assert not closed.ok and "cannot reach" in closed.reason, closed.reason


def test_diagnose_probes_each_tls_connect_endpoint_once(pki: Path, actor: int) -> None:
    eps = [f"tls/{LOOPBACK}:{actor}", f"tls/localhost:{actor}", f"tls/{LOOPBACK}:{actor}",
           f"tcp/{LOOPBACK}:{actor}"]
    conf = make_config(path=SECURITY / "sensor.json5",
                       extra={**tls_files(pki, "sensor-1"), "connect/endpoints": eps})
    got = list(diagnose_connect(conf))
    assert [(p.endpoint, p.ok) for p in got] == [(eps[0], True), (eps[1], False)]


def test_a_sensor_process_with_the_wrong_ca_says_why_no_actor_came(
        pki: Path, actor: int, tmp_path) -> None:
    mission = tmp_path / "m.toml"
    mission.write_text("[mission]\nsensors = 1\njoin_timeout_s = 3\n")
    conf = tmp_path / "sensor.json5"
    text = (SECURITY / "sensor.json5").read_text()
    for old, new in (("/etc/tde/tls/ca.crt", str(pki / "rogue.crt")),
                     ("/etc/tde/tls/sensor.crt", str(pki / "sensor-1.crt")),
                     ("/etc/tde/tls/sensor.key", str(pki / "sensor-1.key")),
                     ("tls/actor:7447", f"tls/{LOOPBACK}:{actor}")):
        assert old in text
        text = text.replace(old, new)
    conf.write_text(text)
    stats = tmp_path / "stats.json"
    out = subprocess.run(
        [sys.executable, "-m", "deploy.main", "sensor", "--id", "1", "--config", str(mission),
         "--zenoh-config", str(conf), "--stats", str(stats)],
        capture_output=True, text=True, timeout=60, cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert out.returncode == 3, out.stderr  # gave up: no Actor
    line = f"tls/{LOOPBACK}:{actor}: the peer's certificate is not trusted by root_ca_certificate"
    assert line in out.stderr, out.stderr

    report = json.loads(stats.read_text())
    assert report["outcome"] == "actor_lost"
    assert len(report["diagnosis"]) == 1 and report["diagnosis"][0].startswith(line)


def test_a_port_that_closes_on_the_client_hello_is_not_a_tls_port(pki: Path) -> None:
    """A listener that reads the ClientHello and hangs up (what a non-TLS service may do)."""
    import socket
    import threading

    server = socket.create_server((LOOPBACK, 0))
    port = server.getsockname()[1]

    def hang_up() -> None:
        conn, _ = server.accept()
        conn.recv(1024)
        conn.close()

    th = threading.Thread(target=hang_up, daemon=True)
    th.start()
    try:
        r = probe_tls(f"tls/{LOOPBACK}:{port}", settings(pki), timeout_s=5.0)
    finally:
        th.join(5)
        server.close()
    assert not r.ok and "may not speak TLS on this port" in r.reason, r.reason


def test_a_host_name_the_resolver_refuses_is_a_reason_not_an_exception(pki: Path) -> None:
    r = probe_tls("tls/" + "a" * 64 + ".example:7447", settings(pki))  # a label over 63
    assert not r.ok and "cannot be looked up" in r.reason, r.reason

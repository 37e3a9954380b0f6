"""Mutual TLS and access control (deploy/security/*.json5, deploy/tls/make_certs.sh).

A throwaway CA and certificates are made in a temporary directory with the shipped
script; the Actor and the Sensors run the shipped json5 files with only the certificate
paths and the endpoints replaced (free loopback ports). Negative checks are made
decisive where the protocol allows: a put the access control must drop is sent *before*
an allowed marker on the same link, and Zenoh keeps a link's messages in order, so once
the marker has arrived the dropped put can no longer come.
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import time
from pathlib import Path

import pytest

from common.transport.conformance import collect, wait_for
from common.transport.zenoh.bus import ZenohBus, ZenohBusError
from common.transport.zenoh.config import get, load_file, make_config
from common.transport.zenoh.endpoints import free_tcp_port

ROOT = Path(__file__).resolve().parents[2]
SECURITY = ROOT / "deploy" / "security"
MAKE_CERTS = ROOT / "deploy" / "tls" / "make_certs.sh"
LOOPBACK = "127.0.0.1"
SENSORS_IN_ACL = (1, 2, 3)

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(90)]


def tls_files(pki: Path, name: str, ca: str = "ca") -> dict[str, str]:
    keys = {"transport/link/tls/root_ca_certificate": str(pki / f"{ca}.crt")}
    for side in ("listen", "connect"):
        keys[f"transport/link/tls/{side}_certificate"] = str(pki / f"{name}.crt")
        keys[f"transport/link/tls/{side}_private_key"] = str(pki / f"{name}.key")
    return keys


def listener(pki: Path, cert: str, name: str) -> tuple[ZenohBus, int]:
    """The Actor's shipped config with ``cert``'s identity on a free tls/ port."""
    for attempt in range(5):
        port = free_tcp_port()
        extra = {**tls_files(pki, cert), "listen/endpoints": [f"tls/{LOOPBACK}:{port}"]}
        try:
            conf = make_config(path=SECURITY / "actor.json5", extra=extra)
            return ZenohBus(conf, name=name), port
        except ZenohBusError:
            if attempt == 4:
                raise
    raise AssertionError("unreachable")


def sensor(pki: Path, cert: str, port: int, *, ca: str = "ca", **extra) -> ZenohBus:
    """The Sensors' shipped config with ``cert``'s identity, dialling tls/127.0.0.1:port."""
    keys = {**tls_files(pki, cert, ca), "connect/endpoints": [f"tls/{LOOPBACK}:{port}"]}
    keys.update(extra)
    return ZenohBus(make_config(path=SECURITY / "sensor.json5", extra=keys), name=cert)


@pytest.fixture
def buses():
    opened: list[ZenohBus] = []
    yield opened
    for bus in opened:
        with contextlib.suppress(Exception):
            bus.close()


def connected(a: ZenohBus, b: ZenohBus) -> bool:
    return b.zid in a.peers() and a.zid in b.peers()


# ------------------------------------------------------------------ the files
def acl(path: Path) -> dict:
    return get(load_file(path), "access_control")


def test_shipped_access_control_matches_the_key_scheme() -> None:
    """Each sensor-N may put only on s/N; nobody but the Actor may put on p."""
    a = acl(SECURITY / "actor.json5")
    assert a["enabled"] and a["default_permission"] == "deny"
    rules = {r["id"]: r for r in a["rules"]}
    subjects = {s["id"]: s for s in a["subjects"]}
    ingress_puts: dict[str, set[str]] = {}
    for policy in a["policies"]:
        for rule in (rules[r] for r in policy["rules"]):
            if "put" in rule["messages"] and "ingress" in rule.get("flows", ["ingress"]):
                for subj in policy["subjects"]:
                    for cn in subjects[subj]["cert_common_names"]:
                        ingress_puts.setdefault(cn, set()).update(rule["key_exprs"])
    assert ingress_puts == {f"sensor-{i}": {f"s/{i}"} for i in SENSORS_IN_ACL}
    assert all(r["permission"] == "allow" for r in a["rules"])  # deny by default only
    s = acl(SECURITY / "sensor.json5")
    assert s["enabled"] and s["default_permission"] == "deny"
    assert [sub["cert_common_names"] for sub in s["subjects"]] == [["actor"]]
    s_rules = {r["id"]: r for r in s["rules"]}
    puts_in = [r["key_exprs"] for r in s["rules"] if "put" in r["messages"]
               and "ingress" in r["flows"]]
    assert puts_in == [["p"]] and all(r in s_rules for p in s["policies"] for r in p["rules"])
    for f in ("actor.json5", "sensor.json5"):  # TLS only, mutual
        conf = load_file(SECURITY / f)  # the file as shipped (no certificates here)
        assert get(conf, "transport/link/protocols") == ["tls"]
        assert get(conf, "transport/link/tls/enable_mtls") is True
        eps = get(conf, "listen/endpoints") + get(conf, "connect/endpoints")
        assert eps and all(e.startswith("tls/") for e in eps)


def test_make_certs_issues_ca_signed_certificates(pki: Path) -> None:
    for name in ("actor", "sensor-1", "sensor-9"):
        out = subprocess.run(["openssl", "verify", "-CAfile", str(pki / "ca.crt"),
                              str(pki / f"{name}.crt")], capture_output=True, text=True)
        assert out.returncode == 0, out.stderr
        text = subprocess.run(["openssl", "x509", "-in", str(pki / f"{name}.crt"), "-noout",
                               "-subject", "-ext", "subjectAltName"], capture_output=True,
                              text=True, check=True).stdout
        assert f"CN = {name}" in text and f"DNS:{name}" in text
    assert "IP Address:127.0.0.1" in subprocess.run(
        ["openssl", "x509", "-in", str(pki / "actor.crt"), "-noout", "-ext", "subjectAltName"],
        capture_output=True, text=True, check=True).stdout
    rogue = subprocess.run(["openssl", "verify", "-CAfile", str(pki / "ca.crt"),
                            str(pki / "rogue.crt")], capture_output=True, text=True)
    assert rogue.returncode != 0
    assert (pki / "sensor-1.key").stat().st_mode & 0o077 == 0  # keys are private


def test_a_key_that_is_not_the_certificates_is_named_before_any_dialling(pki: Path) -> None:
    """The peer would refuse the handshake, and the dialling node retry in silence."""
    from common.transport.zenoh.config import ZenohConfigError, make_config

    pair = {"transport/link/tls/connect_certificate": str(pki / "sensor-1.crt"),
            "transport/link/tls/connect_private_key": str(pki / "sensor-1.key")}
    make_config(extra=pair)
    wrong = {**pair, "transport/link/tls/connect_private_key": str(pki / "sensor-2.key")}
    with pytest.raises(ZenohConfigError, match=r"sensor-2\.key does not go with .*sensor-1\.crt"):
        make_config(extra=wrong)


def test_make_certs_refuses_a_bad_san_and_leaves_no_half_made_node(tmp_path) -> None:
    out = subprocess.run(["bash", str(MAKE_CERTS), str(tmp_path), "actor=IP:999.1.1.1"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "cannot sign 'actor=IP:999.1.1.1'" in out.stderr and "bad ip address" in out.stderr
    assert not (tmp_path / "actor.key").exists() and not (tmp_path / "actor.csr").exists()


# ------------------------------------------------------------------ sessions
def test_authorised_sensor_gets_in_and_receives_plans(pki: Path, buses) -> None:
    actor, port = listener(pki, "actor", "actor")
    buses.append(actor)
    uplink = actor.subscribe("s/*")
    actor.declare_token("l/a")
    s1 = sensor(pki, "sensor-1", port)
    buses.append(s1)
    plans = s1.subscribe("p")
    s1.declare_token("l/s/1")
    assert wait_for(lambda: connected(actor, s1), 10)
    assert wait_for(lambda: "l/a" in s1.alive("l/**"), 5)  # s1's declarations are through
    s1.publish("s/1", b"abstraction")
    assert [(m.key, m.payload) for m in collect(uplink, 1)] == [("s/1", b"abstraction")]
    assert wait_for(lambda: actor.alive("l/s/*") == {"l/s/1"}, 5)
    actor.publish("p", b"plan")
    assert [(m.key, m.payload) for m in collect(plans, 1)] == [("p", b"plan")]
    # the bus's flush round trip passes the access control both ways
    assert s1.flush(2.0) and "actor" in s1.last_flush_acks
    assert actor.flush(2.0) and "sensor-1" in actor.last_flush_acks


def test_sensor_cannot_use_another_sensors_key_or_the_plan_key(pki: Path, buses) -> None:
    actor, port = listener(pki, "actor", "actor")
    buses.append(actor)
    everything = actor.subscribe("**")
    s1 = sensor(pki, "sensor-1", port)
    buses.append(s1)
    assert wait_for(lambda: connected(actor, s1), 10)
    s1.declare_token("l/s/2")  # presence under another Sensor's name
    s1.declare_token("l/s/1")
    assert wait_for(lambda: "l/s/1" in actor.alive("**"), 5)
    for _ in range(3):  # retried: the subscription may reach s1 a moment after the link
        s1.publish("s/2", b"forged")
        s1.publish("p", b"forged plan")
        s1.publish("s/1", b"marker")
        got = collect(everything, 1, timeout=1.0)
        if got:
            break
    assert [(m.key, m.payload) for m in got] == [("s/1", b"marker")]
    time.sleep(0.2)
    assert [m.key for m in everything.drain()] in ([], ["s/1"], ["s/1", "s/1"])
    assert actor.alive("**") == {"l/s/1"}


def test_peer_with_a_certificate_not_in_the_acl_gets_nothing_through(pki: Path, buses) -> None:
    """sensor-9 holds a CA certificate, so TLS lets it in; default deny drops all it sends."""
    actor, port = listener(pki, "actor", "actor")
    buses.append(actor)
    uplink = actor.subscribe("s/*")
    s9 = sensor(pki, "sensor-9", port)
    s1 = sensor(pki, "sensor-1", port)
    buses.extend([s9, s1])
    assert wait_for(lambda: connected(actor, s9) and connected(actor, s1), 10)
    s9.declare_token("l/s/9")
    deadline = time.monotonic() + 1.5
    while time.monotonic() < deadline:
        s9.publish("s/9", b"x")
        s9.publish("s/1", b"x")
        s1.publish("s/1", b"ok")  # control: the authorised Sensor's puts do arrive
        time.sleep(0.05)
    time.sleep(0.2)
    got = {(m.key, m.payload) for m in uplink.drain()}
    assert got == {("s/1", b"ok")}
    assert "l/s/9" not in actor.alive("**")


def test_self_signed_peer_is_refused(pki: Path, buses) -> None:
    actor, port = listener(pki, "actor", "actor")
    buses.append(actor)
    uplink = actor.subscribe("s/*")
    # its own certificate as the only trust anchor: it trusts itself, the Actor does not
    rogue = sensor(pki, "rogue", port, ca="rogue")
    no_cert = sensor(pki, "sensor-1", port, **{"transport/link/tls/enable_mtls": False})
    s1 = sensor(pki, "sensor-1", port)
    buses.extend([rogue, no_cert, s1])
    assert wait_for(lambda: connected(actor, s1), 10)
    deadline = time.monotonic() + 1.5
    while time.monotonic() < deadline:
        for bus in (rogue, no_cert):
            bus.publish("s/1", b"intruder")
        time.sleep(0.05)
    s1.publish("s/1", b"ok")
    got = collect(uplink, 1)
    assert [(m.key, m.payload) for m in got] == [("s/1", b"ok")]
    assert not uplink.drain()
    assert rogue.peers() == set() and no_cert.peers() == set()
    assert actor.peers() == {s1.zid}
    # told to give up when the link cannot be made, the rogue's session fails to open
    with pytest.raises(ZenohBusError, match="open"):
        buses.append(sensor(pki, "rogue", port, ca="rogue", **{
            "connect/timeout_ms": 1000, "connect/exit_on_failure": True}))


def test_only_the_actor_may_send_plans(pki: Path, buses) -> None:
    """A listener with a CA certificate for the dialled address, but not CN "actor"."""
    impostor, port = listener(pki, "impostor", "impostor")
    buses.append(impostor)
    s1 = sensor(pki, "sensor-1", port)
    buses.append(s1)
    plans = s1.subscribe("p")
    assert wait_for(lambda: connected(impostor, s1), 10)  # TLS is fine: same CA, right SAN
    deadline = time.monotonic() + 1.5
    while time.monotonic() < deadline:
        impostor.publish("p", b"forged plan")
        time.sleep(0.05)
    time.sleep(0.2)
    assert not plans.drain()
    # a listener whose certificate lacks a SAN for the dialled address is refused outright
    wrong_name, port2 = listener(pki, "sensor-2", "wrong-name")
    buses.append(wrong_name)
    s1b = sensor(pki, "sensor-1", port2)
    buses.append(s1b)
    time.sleep(1.0)
    assert s1b.peers() == set() and wrong_name.peers() == set()
    assert json.dumps(sorted(s1b.alive("**"))) == "[]"

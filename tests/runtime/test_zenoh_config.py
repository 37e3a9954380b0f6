"""The Zenoh config builder (common/transport/zenoh/config.py): deploy files, layering, link-budget
keys, endpoint and certificate checks, typed errors. No session is opened."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from common.errors import TdeError
from common.transport.zenoh.config import (
    ZenohConfigError,
    ZenohSettings,
    get,
    json5_depth,
    make_config,
)
from common.transport.zenoh.endpoints import check_endpoint, free_tcp_port, tcp_endpoint

ROOT = Path(__file__).resolve().parents[2]


def test_deploy_files_load_with_explicit_endpoints_and_no_multicast() -> None:
    for name, mode in (("actor", "peer"), ("sensor", "peer"), ("router", "router"),
                       ("client", "client")):
        c = make_config(path=ROOT / "deploy" / f"{name}.json5")
        assert get(c, "mode") == mode
        assert get(c, "scouting/multicast/enabled") is False
        assert get(c, "transport/link/tx/lease") == 1000
        assert get(c, "connect/retry")["period_init_ms"] == 100
        assert get(c, "listen/endpoints") or get(c, "connect/endpoints")
    assert (
        get(make_config(path=ROOT / "deploy" / "sensor.json5"), "scouting/gossip/enabled") is False
    )
    # behind a router nothing listens: the Actor's client file must not open 7447
    assert get(make_config(path=ROOT / "deploy" / "client.json5"), "listen/endpoints") == []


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


def test_a_missing_certificate_file_is_named_before_any_dialling(tmp_path) -> None:
    ca = tmp_path / "ca.crt"
    ca.write_text("-----BEGIN CERTIFICATE-----\n(the contents are zenoh's to check)\n")
    extra = {"transport/link/tls/root_ca_certificate": str(ca),
             "transport/link/tls/connect_certificate": str(tmp_path / "sensor.crt")}
    with pytest.raises(ZenohConfigError,
                       match=r"tls/connect_certificate: no such file .*sensor\.crt"):
        make_config(extra=extra)
    make_config(extra={"transport/link/tls/root_ca_certificate": str(ca)})  # present: fine


def test_a_key_file_holding_a_certificate_is_named_before_any_dialling(tmp_path) -> None:
    cert = tmp_path / "sensor.crt"
    cert.write_text("-----BEGIN CERTIFICATE-----\nMIIB\n-----END CERTIFICATE-----\n")
    key = tmp_path / "sensor.key"
    key.write_text("-----BEGIN EC PRIVATE KEY-----\nMHc\n-----END EC PRIVATE KEY-----\n")
    # (a real pair that goes together: tests/deploy/test_security.py)
    swapped = {"transport/link/tls/connect_certificate": str(key),
               "transport/link/tls/connect_private_key": str(cert)}
    with pytest.raises(ZenohConfigError, match=r"connect_certificate: .* holds no PEM certificate"):
        make_config(extra=swapped)
    with pytest.raises(ZenohConfigError, match=r"connect_private_key: .* holds no PEM private key"):
        make_config(extra={"transport/link/tls/connect_private_key": str(cert)})


@pytest.mark.parametrize("key", ["connect", "listen"])
def test_endpoints_written_in_a_json5_file_are_checked_too(tmp_path, key) -> None:
    p = _write(tmp_path, f'{{ {key}: {{ endpoints: ["tcp/127.0.0.1"] }} }}')
    where = rf"bad\.json5: {key}/endpoints: .*not tcp/HOST:PORT"
    with pytest.raises(ZenohConfigError, match=where):
        make_config(path=p)
    per_mode = _write(tmp_path, f'{{ {key}: {{ endpoints: {{ peer: ["tcp/1.2.3.4:99999"] }} }} }}')
    with pytest.raises(ZenohConfigError, match="port 0-65535"):
        make_config(path=per_mode)


def test_a_json5_file_nested_too_deeply_is_refused_before_zenoh_parses_it(tmp_path) -> None:
    """~40000 nested brackets crash zenoh's parser (SIGSEGV); the check refuses them first."""
    deep = _write(tmp_path, "{ a: " + "[" * 40000 + "]" * 40000 + " }")
    with pytest.raises(ZenohConfigError, match="nested more than 64 deep"):
        make_config(path=deep)
    shipped = (ROOT / "deploy" / "security" / "actor.json5").read_text()
    assert json5_depth(shipped) < 64
    assert json5_depth('{ s: "[[[[", /* {{{ */ t: [1] // [[[\n }') == 2


def test_a_tls_file_name_too_long_for_the_file_system_is_a_config_error() -> None:
    with pytest.raises(ZenohConfigError, match="root_ca_certificate"):
        make_config(extra={"transport/link/tls/root_ca_certificate": "/tmp/" + "a" * 300})

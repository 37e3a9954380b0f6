"""Zenoh endpoints and ids: the checks zenoh itself does not make, and free loopback ports.

Zenoh accepts ``tcp/127.0.0.1`` (no port) or port 99999 in ``connect`` and retries it
forever without a word; :func:`check_endpoint` refuses them at once. No zenoh import:
the strings are parsed here.
"""

from __future__ import annotations

import contextlib
import re
import secrets
import socket

from common.params import ConfigError


class ZenohConfigError(ConfigError):
    """A Zenoh configuration (file, key or value) is invalid; the message says which."""


def unique_id() -> str:
    """A fresh random Zenoh id: 16 bytes as 32 lowercase hex digits, no leading zero."""
    while True:
        zid = secrets.token_hex(16)
        if zid[0] != "0":
            return zid


_IP_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")  # endpoints of the form PROTO/HOST:PORT
_IP_ENDPOINT = re.compile(
    rf"({'|'.join(_IP_PROTOCOLS)})/(\[[0-9A-Fa-f:.]+\]|[^/:?#\[\]]+):(\d+)([?#].*)?"
)


def check_endpoint(endpoint: str, what: str = "endpoint") -> str:
    """``endpoint`` if an IP endpoint (tcp/, udp/, tls/, quic/, ws/) has HOST:PORT, port 0-65535.

    Zenoh accepts ``tcp/127.0.0.1`` or port 99999 in ``connect`` and retries it forever
    without a word; other protocols are left to zenoh.
    """
    proto = endpoint.split("/", 1)[0]
    if proto in _IP_PROTOCOLS:
        m = _IP_ENDPOINT.fullmatch(endpoint)
        if m is None or int(m.group(3)) > 65535:
            raise ZenohConfigError(
                f"{what}: {endpoint!r} is not {proto}/HOST:PORT (port 0-65535), "
                f"e.g. {proto}/192.168.1.10:7447"
            )
    return endpoint


def ip_endpoint_parts(endpoint: str) -> tuple[str, str, int] | None:
    """``(protocol, host, port)`` of an IP endpoint ``PROTO/HOST:PORT[?...][#...]`` (the
    brackets of an IPv6 host removed), or None when it is not one."""
    m = _IP_ENDPOINT.fullmatch(endpoint)
    if m is None:
        return None
    return m.group(1), m.group(2).strip("[]"), int(m.group(3))


def ephemeral_port(endpoint: str) -> bool:
    """True if ``endpoint`` is an IP endpoint with port 0 (the OS picks the port on bind)."""
    m = _IP_ENDPOINT.fullmatch(endpoint)
    return m is not None and int(m.group(3)) == 0


def check_node_id(zid: str) -> str:
    """``zid`` if it is a valid Zenoh id (1 to 32 hex digits, no leading zero)."""
    if not re.fullmatch(r"[1-9a-f][0-9a-f]{0,31}", zid):
        raise ZenohConfigError(
            f"node_id: {zid!r} is not a Zenoh id (1-32 lowercase hex digits, no leading 0)"
        )
    return zid


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free on ``host`` a moment ago (bind port 0, read it, release it).

    Another process may take it before you bind it; retry on ``Address already in use``.
    """
    with contextlib.closing(socket.socket(socket.AF_INET, socket.SOCK_STREAM)) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def tcp_endpoint(port: int, host: str = "127.0.0.1") -> str:
    """The zenoh endpoint string ``tcp/HOST:PORT``."""
    return f"tcp/{host}:{port}"

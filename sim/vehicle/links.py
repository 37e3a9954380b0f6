"""Opening the vehicle's MAVLink endpoints with pymavlink: :func:`open_link`, the endpoint
as bound (:func:`bound_endpoint`), and freeing a ``tcpin`` slot whose client hung up."""

from __future__ import annotations

import contextlib
import errno
import socket
import time
from collections.abc import Iterator
from typing import Any

from common.mavlink import mavutil
from common.mavlink.endpoints import VehicleError, check_endpoint


def open_link(endpoint: str, *, sysid: int, compid: int, signing_key: bytes | None,
              link_id: int = 0) -> Any:
    """Open one pymavlink connection (``udpin``/``tcpin`` bind; port 0 picks a free one).

    A ``udpin`` port that is already bound is refused (VehicleError naming the endpoint),
    as ``tcpin`` refuses one: pymavlink binds with SO_REUSEADDR, so without the probe a
    second vehicle would start and silently take the first one's traffic. The bound socket
    then drops SO_REUSEADDR, so a later pymavlink ``udpin`` on the port fails too."""
    scheme, host, port = check_endpoint(endpoint)
    try:
        if scheme == "udpin" and port != 0:
            _probe_udp_port(host, port)
        conn = mavutil.mavlink_connection(
            endpoint, source_system=sysid, source_component=compid, autoreconnect=True,
            udp_timeout=10.0,
        )
        if scheme == "udpin":
            conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 0)
    except OSError as e:
        raise VehicleError(f"endpoint {endpoint!r}: cannot open: {e}") from None
    if signing_key is not None:
        conn.setup_signing(signing_key, sign_outgoing=True, allow_unsigned_callback=None,
                           link_id=link_id)
    return conn


def _probe_udp_port(host: str, port: int) -> None:
    """Bind ``host:port`` without SO_REUSEADDR and let go: OSError when it is taken."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind((host, port))


def bound_endpoint(conn: Any, endpoint: str) -> str:
    """The endpoint as actually bound (resolves port 0 of ``udpin``/``tcpin``)."""
    scheme, _, _ = check_endpoint(endpoint)
    attr = {"udpin": "port", "tcpin": "listen"}.get(scheme)
    sock = getattr(conn, attr, None) if attr else None
    if sock is None:
        return endpoint
    host, port = sock.getsockname()[:2]
    return f"{scheme}:{host}:{port}"


def reap_closed_tcp(conn: Any) -> None:
    """pymavlink's ``tcpin`` never notices a client that hung up; free the slot."""
    if not isinstance(conn, mavutil.mavtcpin) or conn.port is None:
        return
    try:
        data = conn.port.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT)
    except BlockingIOError:
        return
    except OSError:
        data = b""
    if data == b"":
        conn.port.close()
        conn.port = None
        conn.fd = conn.listen.fileno()


@contextlib.contextmanager
def only_to(conn: Any, address: Any) -> Iterator[None]:
    """Meanwhile a ``udpin`` link writes to ``address`` alone (pymavlink writes to every
    client that ever sent to it): an answer goes to the peer that asked, so a ground
    station sharing the Sensor's endpoint is not sent every lockstep COMMAND_ACK. Other
    links, or an address not among the clients, are left as they are."""
    clients = getattr(conn, "clients", None)
    if not isinstance(clients, set) or address not in clients or len(clients) == 1:
        yield
        return
    conn.clients = {address}
    try:
        yield
    finally:
        conn.clients = clients  # one that wrote meanwhile was added to both: keep the set


def recv_from(conn: Any) -> tuple[bytes, Any]:
    """One datagram of a UDP link and its sender's address (``b""``, None: none waiting);
    pymavlink's ``mavudp.recv``, which keeps no sender for a ``udpin`` link."""
    try:
        data, address = conn.port.recvfrom(mavutil.UDP_MAX_PACKET_LEN)
    except OSError as e:
        if e.errno in (errno.EAGAIN, errno.EWOULDBLOCK, errno.ECONNREFUSED):
            return b"", None
        raise
    if conn.udp_server:
        conn.clients.add(address)
        conn.clients_last_alive[address] = time.time()
    return data, address

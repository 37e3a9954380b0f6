"""Why a ``tls/`` link does not come up: a TLS handshake made the way zenoh would make it.

Zenoh (1.10) retries a ``connect`` endpoint whose TLS handshake fails without a word, so a
Sensor with the wrong CA, name or certificate only sees the join timeout. When no Actor has
appeared for a while the Sensor runtime calls :func:`diagnose_connect`, which says in one
line per endpoint what went wrong (``docs/runtime.md``, "Commands"). A probe is one TCP
connection that the peer's zenoh closes; nothing here changes what the node does.
"""

from __future__ import annotations

import socket
import ssl
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

from common.transport.zenoh.config import endpoints_of, get
from common.transport.zenoh.endpoints import ip_endpoint_parts

#: How long a probe waits for the peer to answer, seconds (connect, handshake, alert).
PROBE_TIMEOUT_S = 3.0
#: After the handshake, how long at least to wait for the peer's verdict on our certificate
#: (TLS 1.3 sends it one round trip after the client's handshake is complete), seconds; on a
#: slow link, three times the time the handshake took.
ALERT_WAIT_S = 0.5

_TLS_KEYS = ("root_ca_certificate", "enable_mtls", "connect_certificate",
             "connect_private_key", "verify_name_on_connect")


@dataclass(frozen=True)
class TlsProbe:
    """The outcome of one probe: ``ok`` when the handshake went through and the peer kept
    the link; otherwise ``reason`` says why, naming the setting to look at."""

    endpoint: str
    ok: bool
    reason: str


def tls_settings(config: Any) -> dict[str, Any]:
    """The ``transport/link/tls`` settings of a ``zenoh.Config`` a probe uses."""
    return {k: get(config, f"transport/link/tls/{k}") for k in _TLS_KEYS}


def _host_port(endpoint: str) -> tuple[str, int] | None:
    parts = ip_endpoint_parts(endpoint)
    if parts is None or parts[0] != "tls":
        return None
    return parts[1], parts[2]


def _context(tls: Mapping[str, Any]) -> ssl.SSLContext:
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    ctx.minimum_version = ssl.TLSVersion.TLSv1_2
    ca = tls.get("root_ca_certificate")
    if ca:
        ctx.load_verify_locations(cafile=ca)
    else:
        ctx.load_default_certs()
    ctx.check_hostname = tls.get("verify_name_on_connect") is not False  # zenoh: on by default
    cert, key = tls.get("connect_certificate"), tls.get("connect_private_key")
    if tls.get("enable_mtls") and cert and key:
        ctx.load_cert_chain(cert, key)
    return ctx


def _verify_reason(e: ssl.SSLCertVerificationError, host: str, tls: Mapping[str, Any]) -> str:
    ca = tls.get("root_ca_certificate") or "the system's trust store"
    text = e.verify_message or str(e)
    if "hostname mismatch" in text.lower() or "ip address mismatch" in text.lower():
        return (f"the peer's certificate does not name {host!r}, the host dialled "
                f"({text}): dial a name or address in its subjectAltName, or issue it one "
                f"(verify_name_on_connect)")
    if "expired" in text.lower() or "not yet valid" in text.lower():
        return f"the peer's certificate is out of its validity period ({text})"
    return (f"the peer's certificate is not trusted by root_ca_certificate {ca} ({text}): "
            f"was it issued by that CA?")


def probe_tls(endpoint: str, tls: Mapping[str, Any], *,
              timeout_s: float = PROBE_TIMEOUT_S) -> TlsProbe:
    """Dial ``endpoint`` (``tls/HOST:PORT``) and make the TLS handshake with the settings
    ``tls`` (see :func:`tls_settings`); never raises for what the peer does."""
    hp = _host_port(endpoint)
    if hp is None:
        return TlsProbe(endpoint, False, "not a tls/HOST:PORT endpoint")
    host, port = hp
    try:
        ctx = _context(tls)
    except (OSError, ssl.SSLError, ValueError) as e:
        return TlsProbe(endpoint, False, f"our own TLS files cannot be loaded: {e}")
    try:
        sock = socket.create_connection((host, port), timeout=timeout_s)
    except OSError as e:
        return TlsProbe(endpoint, False, f"cannot reach {host}:{port} over TCP: "
                        f"{e.strerror or e} (is the peer up, and listening there?)")
    except ValueError as e:  # e.g. a host label over 63 characters (IDNA)
        return TlsProbe(endpoint, False, f"host {host!r} cannot be looked up: {e}")
    with sock:
        began = time.monotonic()
        try:
            link = ctx.wrap_socket(sock, server_hostname=host)
        except ssl.SSLCertVerificationError as e:
            return TlsProbe(endpoint, False, _verify_reason(e, host, tls))
        except (ssl.SSLEOFError, ssl.SSLZeroReturnError) as e:  # closed mid-handshake
            return TlsProbe(endpoint, False,
                            f"the peer broke off the TLS handshake ({e}): it may not speak "
                            f"TLS on this port (a tcp/ listener?)")
        except ssl.SSLError as e:
            return TlsProbe(endpoint, False, _refusal(e, tls, during_handshake=True))
        except (OSError, EOFError) as e:  # reset, closed or silent mid-handshake
            return TlsProbe(endpoint, False,
                            f"the peer broke off the TLS handshake ({e or type(e).__name__}): "
                            f"it may not speak TLS on this port (a tcp/ listener?)")
        except ValueError as e:  # a server_hostname ssl cannot encode
            return TlsProbe(endpoint, False, f"host {host!r} cannot be checked: {e}")
        with link:
            link.settimeout(min(timeout_s, max(ALERT_WAIT_S, 3 * (time.monotonic() - began))))
            try:
                data = link.recv(1)
            except TimeoutError:
                return TlsProbe(endpoint, True, "handshake complete; the peer kept the link")
            except ssl.SSLError as e:
                return TlsProbe(endpoint, False, _refusal(e, tls, during_handshake=False))
            except OSError as e:
                return TlsProbe(endpoint, False, _closed(tls, str(e)))
            if not data:
                return TlsProbe(endpoint, False, _closed(tls, "closed"))
            return TlsProbe(endpoint, True, "handshake complete; the peer kept the link")


def _refusal(e: ssl.SSLError, tls: Mapping[str, Any], *, during_handshake: bool) -> str:
    what = (e.reason or str(e)).replace("_", " ").lower()
    if "wrong version" in what or "record layer" in what or "packet length" in what:
        return f"the peer does not speak TLS on this port ({what}): a tcp/ listener?"
    if "alert" in what and ("certificate" in what or "unknown ca" in what):
        return _refused_certificate(tls, what)
    stage = "during" if during_handshake else "right after"
    return f"TLS failed {stage} the handshake: {what}"


def _refused_certificate(tls: Mapping[str, Any], what: str) -> str:
    if not tls.get("enable_mtls") or not tls.get("connect_certificate"):
        return (f"the peer requires a client certificate and we send none ({what}): set "
                f"enable_mtls true and connect_certificate / connect_private_key")
    return (f"the peer refused our certificate {tls.get('connect_certificate')} ({what}): "
            f"is it issued by the CA the peer trusts?")


def _closed(tls: Mapping[str, Any], how: str) -> str:
    if tls.get("enable_mtls"):
        return (f"the peer closed the link right after the handshake ({how}): it probably "
                f"refused our certificate {tls.get('connect_certificate')}")
    return (f"the peer closed the link right after the handshake ({how}): it may require a "
            f"client certificate (enable_mtls)")


def diagnose_connect(config: Any, *, timeout_s: float = PROBE_TIMEOUT_S) -> Iterator[TlsProbe]:
    """Probe every ``tls/`` endpoint in the config's ``connect/endpoints`` (every mode's
    list, when it is one per mode), once each, yielding each result as it is known.

    Each is dialled with Python's :mod:`ssl`, using the same files and checks as zenoh:
    ``root_ca_certificate``; ``connect_certificate`` and ``connect_private_key`` when
    ``enable_mtls``; the name check when ``verify_name_on_connect``. The peer's zenoh sees
    a link that sends nothing after the handshake and closes it.
    """
    tls = tls_settings(config)
    for e in dict.fromkeys(endpoints_of(config, "connect/endpoints")):
        if e.startswith("tls/"):
            yield probe_tls(e, tls, timeout_s=timeout_s)

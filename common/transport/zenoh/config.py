"""Building ``zenoh.Config`` for the Actor, the Sensors and an optional router.

A layered, typed config (:func:`make_config`): house defaults for a deterministic start <
a json5 file (``deploy/actor.json5`` ...) < :class:`ZenohSettings` < raw ``extra`` key
paths. Every failure (missing or malformed file, unknown key, bad value) raises
:class:`ZenohConfigError` naming the file or the key.
"""

from __future__ import annotations

import json
import re
import ssl
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import zenoh

from common.transport.zenoh.endpoints import (
    ZenohConfigError,
    check_endpoint,
    check_node_id,
    unique_id,
)

MODES = ("peer", "client", "router")
SN_RESOLUTIONS = ("8bit", "16bit", "32bit", "64bit")

# Applied only where the loaded configuration leaves the key null.
HOUSE_DEFAULTS: dict[str, Any] = {
    "scouting/multicast/enabled": False,
    # open() waits for the connect endpoints (and gossip-learnt peers) at most this long, ms.
    # Zenoh's 500 ms made every other open in a 3-peer mesh take 0.5 s; 0 lets open() return
    # before the explicit connection is up (first put lost, measured). 100 ms: connected in
    # a few ms when the listener is up, else open() returns after 0.1 s and retries behind.
    "scouting/delay": 100,
    "connect/retry": {"period_init_ms": 100, "period_max_ms": 200},
}


@dataclass(frozen=True, kw_only=True)
class ZenohSettings:
    """Typed overrides of a Zenoh configuration; ``None`` leaves a key as the file/zenoh set it.

    ``connect_timeout_ms``: how long ``open()`` waits for a ``connect`` endpoint
    (``connect/timeout_ms``); a *client* fails at once by default when its router
    is not up yet (measured), give it e.g. 10000 to wait. Peers do not wait: they
    retry in the background.
    Units: ``lease_ms`` milliseconds (``transport/link/tx/lease``: the lease this
    node announces, i.e. how long a frozen copy of *this* node stays alive for
    the others); ``tx_batch_size`` bytes; ``tx_queue_size`` batches per
    priority queue; ``tcp_sndbuf``/``tcp_rcvbuf`` bytes of kernel socket buffer.
    ``sn_resolution`` sets the per-batch sequence-number varint: 4 bytes for ``"32bit"``
    (zenoh's default), 2 for ``"16bit"``, 1 for ``"8bit"``.
    """

    mode: str | None = None
    listen: tuple[str, ...] | None = None
    connect: tuple[str, ...] | None = None
    connect_timeout_ms: int | None = None
    node_id: str | None = None
    lease_ms: int | None = None
    multicast_scouting: bool | None = None
    gossip: bool | None = None
    shared_memory: bool | None = None
    tx_batch_size: int | None = None
    tx_queue_size: int | None = None
    tcp_sndbuf: int | None = None
    tcp_rcvbuf: int | None = None
    sn_resolution: str | None = None

    def __post_init__(self) -> None:
        if self.mode is not None and self.mode not in MODES:
            raise ZenohConfigError(f"mode: {self.mode!r} is not one of {MODES}")
        if self.sn_resolution is not None and self.sn_resolution not in SN_RESOLUTIONS:
            raise ZenohConfigError(
                f"sn_resolution: {self.sn_resolution!r} is not one of {SN_RESOLUTIONS}"
            )
        for name in ("listen", "connect"):
            value = getattr(self, name)
            if value is not None and (
                isinstance(value, str) or not all(isinstance(e, str) for e in value)
            ):
                raise ZenohConfigError(f"{name}: expected a tuple of endpoint strings")
            for endpoint in value or ():
                check_endpoint(endpoint, name)
        positive = (
            "lease_ms",
            "connect_timeout_ms",
            "tx_batch_size",
            "tx_queue_size",
            "tcp_sndbuf",
            "tcp_rcvbuf",
        )
        for name in positive:
            value = getattr(self, name)
            if value is not None and (not isinstance(value, int) or value < 1):
                raise ZenohConfigError(f"{name}: expected a positive integer, got {value!r}")
        if self.tx_batch_size is not None and self.tx_batch_size > 65535:
            raise ZenohConfigError(f"tx_batch_size: {self.tx_batch_size} > 65535 bytes")
        if self.node_id is not None:
            check_node_id(self.node_id)

    def for_link_budget(
        self, *, batch_size: int = 2048, queue_size: int = 1, sndbuf: int = 8192
    ) -> ZenohSettings:
        """The same settings with what a link-budget run needs: bytes really cross the link.

        Shared memory off (else co-located peers bypass the socket), one small
        batch per priority queue and a small socket send buffer, so a slow link
        is not hidden behind seconds of buffering (zenoh queues and socket buffers).
        """
        return replace(
            self,
            shared_memory=False,
            tx_batch_size=batch_size,
            tx_queue_size=queue_size,
            tcp_sndbuf=sndbuf,
        )

    def as_keys(self) -> dict[str, Any]:
        """The zenoh key paths and Python values of the fields that are set."""
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if value is not None:
                out.update(_SETTING_KEYS[f.name](value))
        return out


def _queue_sizes(n: int) -> dict[str, Any]:
    prios = ("control", "real_time", "interactive_high", "interactive_low", "data_high", "data")
    return {f"transport/link/tx/queue/size/{p}": n for p in (*prios, "data_low", "background")}


_SETTING_KEYS = {
    "mode": lambda v: {"mode": v},
    "listen": lambda v: {"listen/endpoints": list(v)},
    "connect": lambda v: {"connect/endpoints": list(v)},
    "connect_timeout_ms": lambda v: {"connect/timeout_ms": v},
    "node_id": lambda v: {"id": v},
    "lease_ms": lambda v: {"transport/link/tx/lease": v},
    "multicast_scouting": lambda v: {"scouting/multicast/enabled": v},
    "gossip": lambda v: {"scouting/gossip/enabled": v},
    "shared_memory": lambda v: {"transport/shared_memory/enabled": v},
    "tx_batch_size": lambda v: {"transport/link/tx/batch_size": v},
    "tx_queue_size": _queue_sizes,
    "tcp_sndbuf": lambda v: {"transport/link/tcp/so_sndbuf": v},
    "tcp_rcvbuf": lambda v: {"transport/link/tcp/so_rcvbuf": v},
    "sn_resolution": lambda v: {"transport/link/tx/sequence_number_resolution": v},
}


def make_config(
    settings: ZenohSettings | None = None,
    *,
    path: str | Path | None = None,
    extra: Mapping[str, Any] | None = None,
) -> zenoh.Config:
    """A ``zenoh.Config``: house defaults < json5 file ``path`` < ``settings`` < ``extra``.

    1. :data:`HOUSE_DEFAULTS`, only where the file leaves the key unset (null): multicast
       scouting off, scouting delay 100 ms (``open()`` waits that long at most for its
       connections), connect retry ``period_init_ms`` 100 / ``period_max_ms`` 200 (a peer
       started before its listener reconnects quickly), and a fresh unique ``id``;
    2. the json5 file ``path``, if given;
    3. the fields of ``settings`` that are set (not None): mode, endpoints, lease, id,
       link-budget knobs;
    4. ``extra``: zenoh's own key paths with Python values.
    """
    origin = str(path) if path is not None else "zenoh config"
    config = load_file(path) if path is not None else zenoh.Config()
    _apply_house_defaults(config, origin)
    if settings is not None:
        apply(config, settings.as_keys(), origin=origin)
    if extra:
        apply(config, extra, origin=origin)
    _check_endpoints(config, origin)
    _check_tls_files(config, origin)
    return config


def endpoints_of(config: zenoh.Config, key: str, mode: str | None = None) -> list[str]:
    """The endpoint strings under ``key`` (``listen/endpoints`` or ``connect/endpoints``):
    one list, or one list per mode (every mode's, in order, or only ``mode``'s)."""
    value = get(config, key)
    if isinstance(value, dict):
        lists = list(value.values()) if mode is None else [value.get(mode) or []]
    else:
        lists = [value or []]
    return [e for eps in lists if isinstance(eps, list) for e in eps if isinstance(e, str)]


def _check_endpoints(config: zenoh.Config, origin: str) -> None:
    """The file's listen and connect endpoints pass :func:`check_endpoint` too (a list, or
    per-mode lists): zenoh would retry a malformed ``connect`` one in silence."""
    for key in ("listen/endpoints", "connect/endpoints"):
        for endpoint in endpoints_of(config, key):
            check_endpoint(endpoint, f"{origin}: {key}")


_TLS_FILES = ("root_ca_certificate", "connect_certificate", "connect_private_key",
              "listen_certificate", "listen_private_key")


def _check_tls_files(config: zenoh.Config, origin: str) -> None:
    """Every certificate or key file the config names must exist: zenoh finds out only
    when it dials, and a connecting node then retries in silence until it gives up."""
    for name in _TLS_FILES:
        value = get(config, f"transport/link/tls/{name}")
        if not (isinstance(value, str) and value):
            continue
        try:
            present = Path(value).is_file()
        except OSError as e:  # e.g. a name over 255 bytes
            raise ZenohConfigError(f"{origin}: transport/link/tls/{name}: {e.strerror}") from None
        if not present:
            raise ZenohConfigError(f"{origin}: transport/link/tls/{name}: no such file {value}")
        want = "PRIVATE KEY-----" if name.endswith("private_key") else "CERTIFICATE-----"
        # (-----BEGIN PRIVATE KEY-----, -----BEGIN EC PRIVATE KEY-----, ...)
        try:
            text = Path(value).read_text(encoding="ascii", errors="replace")
        except OSError as e:
            raise ZenohConfigError(f"{origin}: transport/link/tls/{name}: {e}") from None
        if not re.search(r"-----BEGIN [A-Z ]*" + want, text):
            kind = "private key" if name.endswith("private_key") else "certificate"
            raise ZenohConfigError(
                f"{origin}: transport/link/tls/{name}: {value} holds no PEM {kind} "
                f"(no '-----BEGIN ...{want}' line)"
            )
    for side in ("connect", "listen"):  # a node's key must be its certificate's
        cert = get(config, f"transport/link/tls/{side}_certificate")
        key = get(config, f"transport/link/tls/{side}_private_key")
        if isinstance(cert, str) and cert and isinstance(key, str) and key:
            try:
                ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT).load_cert_chain(cert, key)
            except ssl.SSLError as e:
                raise ZenohConfigError(
                    f"{origin}: transport/link/tls/{side}_private_key {key} does not go with "
                    f"{side}_certificate {cert} ({e.reason or e}): the peer would refuse the "
                    f"handshake in silence"
                ) from None


#: Limits on a json5 file before zenoh parses it: ~40000 nested brackets crash zenoh's
#: parser with a stack overflow (SIGSEGV, measured); real configs are a few kB, 6 deep.
MAX_CONFIG_BYTES = 1 << 20
MAX_CONFIG_DEPTH = 64


def json5_depth(text: str) -> int:
    """The deepest nesting of ``[``/``{`` in json5 ``text`` (strings and comments skipped)."""
    depth = deepest = i = 0
    n = len(text)
    while i < n:
        ch = text[i]
        if ch in "\"'":
            i += 1
            while i < n and text[i] != ch:
                i += 2 if text[i] == "\\" else 1
        elif text.startswith("//", i):
            i = text.find("\n", i)
            i = n if i < 0 else i
        elif text.startswith("/*", i):
            i = text.find("*/", i + 2)
            i = n if i < 0 else i + 1
        elif ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in "]}":
            depth -= 1
        i += 1
    return deepest


def load_file(path: str | Path) -> zenoh.Config:
    """Read a json5 configuration file (unknown keys are errors)."""
    p = Path(path)
    if not p.is_file():
        raise ZenohConfigError(f"{p}: no such zenoh config file")
    try:
        size = p.stat().st_size
        text = p.read_bytes().decode("utf-8", errors="replace") if size <= MAX_CONFIG_BYTES else ""
    except OSError as e:
        raise ZenohConfigError(f"{p}: cannot read: {e.strerror or e}") from None
    if size > MAX_CONFIG_BYTES:
        raise ZenohConfigError(f"{p}: {size} bytes, more than a zenoh config needs "
                               f"({MAX_CONFIG_BYTES})")
    if json5_depth(text) > MAX_CONFIG_DEPTH:  # zenoh's parser would overflow its stack
        raise ZenohConfigError(f"{p}: arrays or objects nested more than {MAX_CONFIG_DEPTH} "
                               f"deep")
    try:
        return zenoh.Config.from_file(str(p))
    except zenoh.ZError as e:
        raise ZenohConfigError(f"{p}: invalid zenoh config: {_clean(e, locate=True)}") from e


def apply(config: zenoh.Config, values: Mapping[str, Any], *, origin: str = "zenoh config") -> None:
    """Set each zenoh key path to its (JSON-serialisable) Python value."""
    for key, value in values.items():
        try:
            config.insert_json5(key, json.dumps(value))
        except (zenoh.ZError, TypeError, ValueError) as e:
            raise ZenohConfigError(f"{origin}: key {key!r} = {value!r}: {_clean(e)}") from e


def get(config: zenoh.Config, key: str) -> Any:
    """The current value under a zenoh key path, as a Python value (None when unset)."""
    try:
        return json.loads(config.get_json(key))
    except zenoh.ZError as e:
        raise ZenohConfigError(f"zenoh config: key {key!r}: {_clean(e)}") from e


def _apply_house_defaults(config: zenoh.Config, origin: str) -> None:
    unset = {k: v for k, v in HOUSE_DEFAULTS.items() if get(config, k) is None}
    if get(config, "id") is None:
        unset["id"] = unique_id()
    apply(config, unset, origin=origin)


def _clean(err: BaseException, *, locate: bool = False) -> str:
    """Zenoh's error text without the Rust source location (and without the debug dump
    of a json5 error around its message)."""
    text = re.sub(r"\s+at /\S+\.rs:\d+\.?", "", str(err)).strip()

    def plain(m: re.Match) -> str:
        where = f" (line {m.group(2)}, column {m.group(3)})" if locate and m.group(2) else ""
        return m.group(1) + where  # a location only means something in a file

    return _DEBUG_MESSAGE.sub(plain, text)


# serde's debug form of an error, e.g. Json5Err(Message { msg: "...", location: Some(...) })
_DEBUG_MESSAGE = re.compile(
    r'(?:Json5Err\()?Message \{ msg: "(.*?)", location: '
    r"(?:Some\(Location \{ line: (\d+), column: (\d+) \}\)|None) \}\)?", re.S)

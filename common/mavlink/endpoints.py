"""How a MAVLink endpoint and a signing key are written, checked the same way by the vehicle
(``tde vehicle --mavlink``) and the Sensor's client (``tde sensor --vehicle``):
:func:`check_endpoint` (``SCHEME:HOST:PORT``), :func:`signing_key_from_text` and
:func:`read_signing_key_file`. Every bad value raises :class:`VehicleError` naming it.

Pure: no pymavlink; the only I/O is reading a key file.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from common.errors import TdeError

ENDPOINT_SCHEMES = ("udpin", "udpout", "tcpin", "tcp")
#: The schemes that connect to a peer (the others listen).
CONNECTING_SCHEMES = ("udpout", "tcp")


class VehicleError(TdeError, ValueError):
    """Bad vehicle configuration or endpoint; the message names the field."""


def read_signing_key_file(path: Path) -> str:
    """The text of a signing-key file (for :func:`signing_key_from_text`); VehicleError
    naming the file if it cannot be read."""
    try:
        return Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise VehicleError(f"{path}: cannot read the signing key: {e}") from None


def signing_key_from_text(text: str) -> bytes:
    """A 32-byte MAVLink 2 signing key: 64 hex digits as they are, anything else is a
    passphrase hashed with SHA-256 (the convention of MAVProxy's ``signing setup``)."""
    text = text.strip()
    if not text:
        raise VehicleError("signing key: empty")
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    return hashlib.sha256(text.encode("utf-8")).digest()


def check_endpoint(endpoint: str) -> tuple[str, str, int]:
    """Split ``scheme:host:port`` (schemes: udpin, udpout, tcpin, tcp), naming what is wrong.

    Port 0 (any free port) is only for the listening schemes, udpin and tcpin: a
    connecting endpoint on port 0 would send nowhere."""
    parts = endpoint.split(":")
    if len(parts) != 3 or parts[0] not in ENDPOINT_SCHEMES or not parts[1]:
        raise VehicleError(
            f"endpoint {endpoint!r}: expected SCHEME:HOST:PORT with SCHEME one of "
            f"{', '.join(ENDPOINT_SCHEMES)}"
        )
    try:
        port = int(parts[2])
    except ValueError:
        raise VehicleError(f"endpoint {endpoint!r}: port {parts[2]!r} is not a number") from None
    if not 0 <= port <= 65535:
        raise VehicleError(f"endpoint {endpoint!r}: port {port} out of range")
    if port == 0 and parts[0] in CONNECTING_SCHEMES:
        raise VehicleError(f"endpoint {endpoint!r}: port 0 (any free port) is only for the "
                           f"listening schemes udpin and tcpin")
    return parts[0], parts[1], port

"""Start a simulated vehicle as a subprocess on a free port, and stop it cleanly.

``start_vehicle(sysid=3)`` runs ``python -m sim.vehicle.cli --id 3 --mavlink
udpin:127.0.0.1:0 ...``: the vehicle binds a free port itself (no race between
choosing and binding), prints ``READY sysid=3 udpin:127.0.0.1:PORT`` and the helper
returns a :class:`VehicleProcess` whose ``endpoint`` is what a client passes to
pymavlink (``udpout:127.0.0.1:PORT``, or ``tcp:...`` for ``transport="tcp"``).
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from common.errors import TdeError
from sim.parent_death import die_with_parent, read_line_with, stop_child

_ROOT = Path(__file__).resolve().parents[2]
_CLIENT_SCHEME = {"udpin": "udpout", "tcpin": "tcp", "udpout": "udpin", "tcp": "tcpin"}


class VehicleProcessError(TdeError, RuntimeError):
    """The vehicle subprocess did not start (the message carries its exit status)."""


def client_endpoint(vehicle_endpoint: str) -> str:
    """The endpoint a controller opens to talk to a vehicle bound at ``vehicle_endpoint``
    (``udpin:H:P`` -> ``udpout:H:P``, ``tcpin:H:P`` -> ``tcp:H:P``, and back)."""
    scheme, _, rest = vehicle_endpoint.partition(":")
    if scheme not in _CLIENT_SCHEME or not rest:
        raise VehicleProcessError(f"endpoint {vehicle_endpoint!r}: unknown scheme {scheme!r}")
    return f"{_CLIENT_SCHEME[scheme]}:{rest}"


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port that was free a moment ago (for peers that cannot bind port 0 themselves)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


@dataclass
class VehicleProcess:
    """A running vehicle subprocess. Use as a context manager or call :meth:`stop`."""

    sysid: int
    vehicle_endpoint: str
    endpoint: str
    process: subprocess.Popen[bytes]

    def alive(self) -> bool:
        return self.process.poll() is None

    def stop(self, timeout: float = 5.0) -> int:
        """SIGTERM, wait up to ``timeout`` s, then SIGKILL. Returns the exit status."""
        return stop_child(self.process, timeout)

    def __enter__(self) -> VehicleProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _read_ready(proc: subprocess.Popen[bytes], timeout: float) -> str:
    """The vehicle's ``READY ...`` line (raw reads: no buffering hides a line from select)."""
    line, code = read_line_with(proc, b"READY ", timeout)
    if line is not None:
        return line.decode("ascii", "replace")
    if code is not None:
        raise VehicleProcessError(f"vehicle exited with status {code} before READY")
    raise VehicleProcessError(f"vehicle did not report READY within {timeout:g} s")


def start_vehicle(
    *,
    sysid: int,
    transport: str = "udp",
    host: str = "127.0.0.1",
    extra_args: Sequence[str] = (),
    ready_timeout: float = 20.0,
    python: str = sys.executable,
    stderr: IO[Any] | int | None = None,
    with_parent: bool = False,
) -> VehicleProcess:
    """Start ``tde vehicle`` for ``sysid`` on a free ``transport`` ("udp" or "tcp") port.

    ``extra_args`` are further ``tde vehicle`` flags (``--speedup 10``, ``--lockstep``,
    ``--signing-key ...``); ``stderr`` is where its log goes (default: inherited);
    ``with_parent``: on Linux it gets SIGTERM when this process dies, SIGKILLed included
    (:mod:`sim.parent_death`; call from the thread that outlives it, the main one)."""
    if transport not in ("udp", "tcp"):
        raise VehicleProcessError(f"transport must be 'udp' or 'tcp', got {transport!r}")
    cmd = [python, "-m", "sim.vehicle.cli", "--id", str(sysid),
           "--mavlink", f"{transport}in:{host}:0", *extra_args]
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(_ROOT), env.get("PYTHONPATH")) if p)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=stderr, stdin=subprocess.DEVNULL,
                            env=env, preexec_fn=die_with_parent() if with_parent else None)
    try:
        line = _read_ready(proc, ready_timeout)
    except BaseException:
        proc.kill()
        proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()
        raise
    bound = line.split()[2]
    return VehicleProcess(sysid=sysid, vehicle_endpoint=bound, endpoint=client_endpoint(bound),
                          process=proc)

"""Children that die with their parent: Linux's parent-death signal, from a ``preexec_fn``.

``tde launch`` starts the Actor, the Sensors and the vehicles with ``--exit-with-parent``
(each watches its parent's pid, :func:`common.cli.lifecycle.watch_parent`); on Linux the
kernel also sends them SIGTERM the moment the launcher's process dies, SIGKILL included
(``prctl(PR_SET_PDEATHSIG)``), which works even when a child's Python threads are stuck.
Elsewhere :func:`die_with_parent` is None and the watch alone remains.

The signal comes when the *thread* that started the child ends, so the launcher starts its
children from its main thread.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import select
import signal
import subprocess
import sys
import time
from collections.abc import Callable

PR_SET_PDEATHSIG = 1


def _libc() -> ctypes.CDLL | None:
    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    except OSError:
        return None


_LIBC = _libc()  # loaded here, in the parent: the child between fork and exec only calls it


def die_with_parent(sig: int = signal.SIGTERM) -> Callable[[], None] | None:
    """A ``preexec_fn`` giving the child ``sig`` when this process dies (None: not Linux).

    If this process died before the child set it, the child exits at once (status 1)."""
    if _LIBC is None:
        return None
    libc, parent = _LIBC, os.getpid()

    def preexec() -> None:
        libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
        if os.getppid() != parent:
            os._exit(1)

    return preexec


def stop_child(process: subprocess.Popen, timeout: float = 5.0) -> int:
    """SIGTERM, wait up to ``timeout`` s, then SIGKILL; close its stdout pipe; the exit
    status (a vehicle's, a viewer's: the children a command started and now stops)."""
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(timeout)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout)
    if process.stdout is not None:
        process.stdout.close()
    return int(process.returncode)


def read_line_with(process: subprocess.Popen, prefix: bytes, timeout: float
                   ) -> tuple[bytes | None, int | None]:
    """The first line of ``process``'s stdout pipe that starts with ``prefix`` (raw reads:
    ``select`` sees every byte), within ``timeout`` s: ``(line, None)``; ``(None, None)`` if
    none came in time, ``(None, status)`` if the child exited first."""
    assert process.stdout is not None
    fd, buf = process.stdout.fileno(), b""
    deadline = time.monotonic() + timeout
    while True:
        for line in buf.split(b"\n")[:-1]:
            if line.startswith(prefix):
                return line, None
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return None, None
        ready, _, _ = select.select([fd], [], [], remaining)
        if not ready:
            continue
        chunk = os.read(fd, 4096)
        if not chunk:
            return None, process.wait(timeout=5)
        buf += chunk

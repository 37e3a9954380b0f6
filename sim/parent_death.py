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
import signal
import sys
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

"""Process lifecycle helpers shared by the Zenoh peers and the vehicle shim.

A child started by ``tde launch`` must not outlive the launcher, even when the
launcher is SIGKILLed and cannot stop it: with ``--exit-with-parent`` the child
watches its parent process id and stops itself when it changes (the child was
re-parented, so its parent is gone).
"""

from __future__ import annotations

import logging
import os
import threading

#: How often the parent is checked, in seconds.
PARENT_POLL_S = 0.5


def watch_parent(stop: threading.Event, log: logging.Logger,
                 poll_s: float = PARENT_POLL_S) -> threading.Thread:
    """Set ``stop`` once the current parent process is gone; returns the daemon thread."""
    parent = os.getppid()

    def watch() -> None:
        while not stop.wait(poll_s):
            if os.getppid() != parent:
                log.warning("parent process %d is gone; stopping", parent)
                stop.set()

    thread = threading.Thread(target=watch, name="parent-watch", daemon=True)
    thread.start()
    return thread

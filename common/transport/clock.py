"""The runtimes' clock, injected: wall time in the processes, virtual time in tests.

Deadlines, leases and "Actor lost" are measured in seconds of :meth:`Clock.now`; every wait
goes through :meth:`Clock.sleep` or :meth:`Clock.receive`. :class:`SystemClock` is the real
monotonic clock. :class:`VirtualClock` is trio's ``MockClock`` with ``autojump``: time
stands still while there is work and jumps straight to the next deadline when the caller
would block, so a 30 s round deadline passes in microseconds and the same code is tested
at its real settings. (The vehicle's simulated-time clocks are :mod:`sim.vehicle.clocks`.)
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol

from common.transport.bus import Inbox, Message


class Clock(Protocol):
    """A monotonic time source, in seconds, and the waits measured in it."""

    def now(self) -> float: ...

    def sleep(self, seconds: float) -> None: ...

    def receive(self, sub: Inbox, timeout: float) -> Message | None:
        """The next message of ``sub``, waiting up to ``timeout`` s; None if none came."""
        ...


class SystemClock:
    """Wall time: :func:`time.monotonic` (system-wide on Linux, so comparable across
    processes of one machine); waits block the thread."""

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        time.sleep(max(0.0, seconds))

    def receive(self, sub: Inbox, timeout: float) -> Message | None:
        return sub.get(timeout=max(0.0, timeout))


class VirtualClock:
    """Virtual time for single-threaded tests (autojump, as trio's ``MockClock``).

    ``now()`` starts at ``start`` and moves only when the caller waits: ``sleep(s)`` and a
    ``receive`` that finds nothing first run ``idle()`` (the test's other parties, e.g.
    every Sensor polling its inbox), look again, and only then advance the time by the
    whole wait. ``at(when, fn)`` runs ``fn`` once the time reaches ``when`` (a Sensor
    killed at second 12, a token that expires): the time stops at each such instant, so
    an event is never skipped over.
    """

    def __init__(self, start: float = 0.0, idle: Callable[[], None] | None = None) -> None:
        self._t = float(start)
        self.idle = idle or (lambda: None)
        self._events: list[tuple[float, int, Callable[[], None]]] = []

    def now(self) -> float:
        return self._t

    def at(self, when: float, fn: Callable[[], None]) -> None:
        """Run ``fn()`` when the virtual time reaches ``when`` (seconds)."""
        self._events.append((float(when), len(self._events), fn))
        self._events.sort()

    def _advance(self, seconds: float) -> None:
        end = self._t + max(0.0, seconds)
        while self._events and self._events[0][0] <= end:
            when, _, fn = self._events.pop(0)
            self._t = max(self._t, when)
            fn()
        self._t = end

    def sleep(self, seconds: float) -> None:
        self.idle()
        self._advance(seconds)

    def receive(self, sub: Inbox, timeout: float) -> Message | None:
        msg = sub.get(timeout=None)
        if msg is not None:
            return msg
        self.idle()
        msg = sub.get(timeout=None)
        if msg is None:
            self._advance(timeout)
        return msg

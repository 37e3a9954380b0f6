"""Delivery schedulers for the link model: virtual time (sim, tests) and real time (runtime)."""

from __future__ import annotations

import heapq
import itertools
import threading
import time
from collections.abc import Callable

Clock = Callable[[], float]

class VirtualScheduler:
    """Deliveries held until :meth:`run_due` is called with a later virtual time (sim, tests)."""

    def __init__(self) -> None:
        self._heap: list[tuple[float, int, Callable[[], None]]] = []
        self._seq = itertools.count()

    def schedule(self, at: float, action: Callable[[], None]) -> None:
        heapq.heappush(self._heap, (at, next(self._seq), action))

    def run_due(self, now: float) -> int:
        """Run, in time order (ties: in scheduling order), every action due by ``now``."""
        n = 0
        while self._heap and self._heap[0][0] <= now:
            _, _, action = heapq.heappop(self._heap)
            action()
            n += 1
        return n

    def pending(self) -> int:
        return len(self._heap)

    def wait_idle(self, timeout: float) -> bool:
        return not self._heap

    def close(self) -> int:
        n, self._heap = len(self._heap), []
        return n


class ThreadScheduler:
    """Real-time deliveries: one daemon thread runs each action when ``clock()`` reaches its time.

    ``clock`` must tick in real seconds (time.monotonic). An action that raises
    is counted in ``failed``; :meth:`close` cancels what is still pending.
    """

    def __init__(self, clock: Clock = time.monotonic) -> None:
        self.clock = clock
        self.failed = 0
        self._heap: list[tuple[float, int, Callable[[], None]]] = []
        self._seq = itertools.count()
        self._cv = threading.Condition()
        self._running = 0
        self._closed = False
        self._thread = threading.Thread(target=self._loop, name="link-delivery", daemon=True)
        self._thread.start()

    def schedule(self, at: float, action: Callable[[], None]) -> None:
        with self._cv:
            if self._closed:
                raise RuntimeError("scheduler is closed")
            heapq.heappush(self._heap, (at, next(self._seq), action))
            self._cv.notify_all()

    def pending(self) -> int:
        with self._cv:
            return len(self._heap) + self._running

    def wait_idle(self, timeout: float) -> bool:
        """Wait until nothing is pending (True) or ``timeout`` seconds passed (False)."""
        with self._cv:
            return self._cv.wait_for(lambda: not self._heap and not self._running, timeout)

    def close(self) -> int:
        """Stop the thread; return how many pending deliveries were cancelled."""
        with self._cv:
            if self._closed:
                return 0
            self._closed = True
            n, self._heap = len(self._heap), []
            self._cv.notify_all()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)
        return n

    def _loop(self) -> None:
        with self._cv:
            while not self._closed:
                if not self._heap:
                    self._cv.wait()
                    continue
                wait = self._heap[0][0] - self.clock()
                if wait > 0:
                    self._cv.wait(wait)
                    continue
                _, _, action = heapq.heappop(self._heap)
                self._running += 1
                self._cv.release()
                try:
                    action()
                except Exception:  # a failed delivery is counted, not fatal
                    self.failed += 1
                finally:
                    self._cv.acquire()
                    self._running -= 1
                    self._cv.notify_all()

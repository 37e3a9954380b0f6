"""The small bus interface the node logic talks through, and its in-memory implementation.

The Actor's and Sensors' node logic only ever publishes raw ``bytes`` under a
short key and reads from bounded :class:`Inbox` queues; membership is a set
of live presence tokens. The in-process simulator uses :class:`InMemoryHub`;
the distributed runtime uses the Zenoh implementation (``common/transport/zenoh/bus.py``)
behind the same interface. ``common/transport/conformance.py`` holds the one suite
both must pass.

Key expressions follow Zenoh's rules for the subset we use: keys are
``/``-separated chunks, ``*`` matches exactly one chunk, ``**`` any number
(including none).
"""

from __future__ import annotations

import threading
import time
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True)
class Message:
    """One delivered message: the key it was published under and its bytes."""

    key: str
    payload: bytes


class Inbox:
    """A bounded, thread-safe FIFO of delivered messages.

    When full, a new arrival is refused and counted in ``dropped`` (what is
    already queued is never evicted by a flood).
    """

    def __init__(self, capacity: int = 1024) -> None:
        if capacity < 1:
            raise ValueError("inbox capacity must be >= 1")
        self.capacity = capacity
        self.dropped = 0
        self._q: deque[Message] = deque()
        self._cv = threading.Condition()

    def put(self, msg: Message) -> bool:
        with self._cv:
            if len(self._q) >= self.capacity:
                self.dropped += 1
                return False
            self._q.append(msg)
            self._cv.notify_all()
            return True

    def get(self, timeout: float | None = None) -> Message | None:
        """The oldest message, waiting up to ``timeout`` seconds (None: do not wait)."""
        with self._cv:
            if not self._q and timeout:
                deadline = time.monotonic() + timeout
                while not self._q:
                    left = deadline - time.monotonic()
                    if left <= 0 or not self._cv.wait(left):
                        break
            return self._q.popleft() if self._q else None

    def drain(self) -> list[Message]:
        with self._cv:
            out = list(self._q)
            self._q.clear()
            return out

    def __len__(self) -> int:
        with self._cv:
            return len(self._q)


def key_matches(expr: str, key: str) -> bool:
    """Zenoh-style match of ``key`` against ``expr`` (``*`` one chunk, ``**`` any chunks)."""
    return _match(expr.split("/"), key.split("/"))


def _match(e: list[str], k: list[str]) -> bool:
    if not e:
        return not k
    if e[0] == "**":
        return any(_match(e[1:], k[i:]) for i in range(len(k) + 1))
    if not k:
        return False
    return (e[0] == "*" or e[0] == k[0]) and _match(e[1:], k[1:])


class Bus(ABC):
    """What node logic may do with the network. Implementations must pass the conformance suite."""

    name: str

    @abstractmethod
    def publish(self, key: str, payload: bytes) -> None:
        """Send ``payload`` under ``key`` to every matching subscriber (own ones included)."""

    @abstractmethod
    def subscribe(self, key_expr: str, *, capacity: int = 1024) -> Inbox:
        """Start delivering messages matching ``key_expr`` into a new bounded inbox."""

    @abstractmethod
    def declare_token(self, key: str) -> None:
        """Announce presence under ``key`` for as long as this bus is open (liveliness)."""

    @abstractmethod
    def alive(self, key_expr: str) -> set[str]:
        """Keys of the presence tokens currently alive that match ``key_expr``."""

    def flush(self, timeout: float = 1.0) -> bool:
        """Wait until what was published so far has reached the subscribers.

        True when that is confirmed (in memory delivery is synchronous, so always).
        """
        return True

    @abstractmethod
    def close(self) -> None:
        """Leave the bus: tokens vanish, inboxes stop receiving."""

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class ForwardingBus(Bus):
    """A bus that passes everything on to ``inner``; subclasses override what they change."""

    def __init__(self, inner: Bus) -> None:
        self.inner = inner
        self.name = inner.name

    def publish(self, key: str, payload: bytes) -> None:
        self.inner.publish(key, payload)

    def subscribe(self, key_expr: str, *, capacity: int = 1024) -> Inbox:
        return self.inner.subscribe(key_expr, capacity=capacity)

    def declare_token(self, key: str) -> None:
        self.inner.declare_token(key)

    def alive(self, key_expr: str) -> set[str]:
        return self.inner.alive(key_expr)

    def flush(self, timeout: float = 1.0) -> bool:
        return self.inner.flush(timeout) is not False

    def close(self) -> None:
        self.inner.close()


class InMemoryHub:
    """A process-local network: every :meth:`bus` is a node attached to it.

    Delivery is synchronous and ordered: when ``publish`` returns, every
    matching inbox holds the message. ``on_publish`` hooks (test doubles,
    link models) may observe, delay or drop traffic: a hook returns False to
    drop the message.
    """

    def __init__(self) -> None:
        self._lock = threading.RLock()
        self._subs: list[tuple[str, Inbox, InMemoryBus]] = []
        self._tokens: dict[str, InMemoryBus] = {}
        self.hooks: list[Callable[[str, str, bytes], bool]] = []

    def bus(self, name: str) -> InMemoryBus:
        return InMemoryBus(self, name)

    def _publish(self, sender: str, key: str, payload: bytes) -> None:
        with self._lock:
            if not all(hook(sender, key, payload) for hook in self.hooks):
                return
            targets = [inbox for expr, inbox, _ in self._subs if key_matches(expr, key)]
        msg = Message(key, bytes(payload))
        for inbox in targets:
            inbox.put(msg)

    def _detach(self, bus: InMemoryBus) -> None:
        with self._lock:
            self._subs = [s for s in self._subs if s[2] is not bus]
            self._tokens = {k: b for k, b in self._tokens.items() if b is not bus}


class InMemoryBus(Bus):
    """One node's view of an :class:`InMemoryHub`."""

    def __init__(self, hub: InMemoryHub, name: str) -> None:
        self.hub = hub
        self.name = name
        self.closed = False

    def publish(self, key: str, payload: bytes) -> None:
        if self.closed:
            raise RuntimeError(f"bus {self.name!r} is closed")
        self.hub._publish(self.name, key, payload)

    def subscribe(self, key_expr: str, *, capacity: int = 1024) -> Inbox:
        inbox = Inbox(capacity)
        with self.hub._lock:
            self.hub._subs.append((key_expr, inbox, self))
        return inbox

    def declare_token(self, key: str) -> None:
        with self.hub._lock:
            self.hub._tokens[key] = self

    def alive(self, key_expr: str) -> set[str]:
        with self.hub._lock:
            return {k for k in self.hub._tokens if key_matches(key_expr, k)}

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.hub._detach(self)

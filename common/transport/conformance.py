"""The conformance suite every :class:`~common.transport.bus.Bus` implementation must pass.

Subclass :class:`BusConformance` in a pytest file (an example is in its docstring), or call
:func:`check_bus` without pytest. Delivery may be asynchronous: every check waits (bounded)
for the expected state instead of assuming it. A failed check raises AssertionError;
pytest is not imported.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator

from common.transport.bus import Bus, Inbox, Message

WAIT_S = 5.0


def wait_for(cond: Callable[[], bool], timeout: float = WAIT_S) -> bool:
    """Poll ``cond`` until it holds or ``timeout`` seconds passed; its last value."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.005)
    return cond()


def collect(inbox: Inbox, n: int, timeout: float = WAIT_S) -> list[Message]:
    """Up to ``n`` messages from ``inbox``, waiting at most ``timeout`` seconds in all."""
    out: list[Message] = []
    deadline = time.monotonic() + timeout
    while len(out) < n and time.monotonic() < deadline:
        m = inbox.get(timeout=0.05)
        if m is not None:
            out.append(m)
    return out


class BusConformance:
    """Behaviour the node logic relies on; one implementation per subclass.

    Implement ``buses(n)``, a context manager yielding ``n`` connected buses, closed on
    exit; pytest collects the inherited ``test_*`` methods::

        # test_my_bus.py
        import contextlib
        from common.transport.conformance import BusConformance, closing_all
        from mypkg.bus import MyNetwork

        class TestMyBus(BusConformance):
            @contextlib.contextmanager
            def buses(self, n):
                net = MyNetwork()
                with closing_all([net.bus(f"n{i}") for i in range(n)]) as buses:
                    yield buses

    Override :meth:`settle` if subscriptions take time to propagate.
    """

    def buses(self, n: int) -> contextlib.AbstractContextManager[list[Bus]]:
        raise NotImplementedError

    def settle(self) -> None:
        """Give an asynchronous bus time to propagate subscriptions (no-op by default)."""

    def test_delivers_bytes_in_order(self) -> None:
        with self.buses(2) as (a, b):
            inbox = b.subscribe("s/*")
            self.settle()
            payloads = [bytes([i % 256]) * (i % 7) for i in range(100)]
            for p in payloads:
                a.publish("s/1", p)
            got = collect(inbox, len(payloads))
            assert [m.payload for m in got] == payloads
            assert {m.key for m in got} == {"s/1"}

    def test_every_byte_value_survives(self) -> None:
        with self.buses(2) as (a, b):
            inbox = b.subscribe("x")
            self.settle()
            blob = bytes(range(256)) * 3
            a.publish("x", blob)
            a.publish("x", b"")
            got = collect(inbox, 2)
            assert [m.payload for m in got] == [blob, b""]

    def test_key_expressions(self) -> None:
        with self.buses(2) as (a, b):
            one = b.subscribe("s/*")
            anyd = b.subscribe("t/**")
            exact = b.subscribe("p")
            self.settle()
            for key in ("s/1", "s/2/x", "t", "t/a/b", "p", "pp", "q"):
                a.publish(key, key.encode())
            assert wait_for(lambda: len(one) >= 1 and len(anyd) >= 2 and len(exact) >= 1)
            time.sleep(0.05)
            assert [m.key for m in one.drain()] == ["s/1"]
            assert [m.key for m in anyd.drain()] == ["t", "t/a/b"]
            assert [m.key for m in exact.drain()] == ["p"]

    def test_own_messages_reach_own_subscribers(self) -> None:
        with self.buses(1) as (a,):
            inbox = a.subscribe("p")
            self.settle()
            a.publish("p", b"hello")
            assert [m.payload for m in collect(inbox, 1)] == [b"hello"]

    def test_inbox_is_bounded_and_counts_drops(self) -> None:
        with self.buses(2) as (a, b):
            inbox = b.subscribe("f", capacity=5)
            self.settle()
            for i in range(20):
                a.publish("f", bytes([i]))
            assert wait_for(lambda: len(inbox) + inbox.dropped >= 20)
            assert len(inbox) == 5 and inbox.dropped == 15
            assert [m.payload for m in inbox.drain()] == [bytes([i]) for i in range(5)]

    def test_presence_tokens_follow_membership(self) -> None:
        with self.buses(3) as (a, b, c):
            b.declare_token("m/s/1")
            c.declare_token("m/s/2")
            assert wait_for(lambda: a.alive("m/s/*") == {"m/s/1", "m/s/2"})
            c.close()
            assert wait_for(lambda: a.alive("m/s/*") == {"m/s/1"})

    def test_closed_bus_refuses_to_publish(self) -> None:
        with self.buses(1) as (a,):
            a.close()
            try:
                a.publish("p", b"x")
            except Exception:  # any refusal is fine, silence is not
                return
            raise AssertionError("publish on a closed bus did not raise")


@contextlib.contextmanager
def closing_all(buses: list[Bus]) -> Iterator[list[Bus]]:
    """Yield ``buses``, then close each of them (errors on close are ignored)."""
    try:
        yield buses
    finally:
        for bus in buses:
            with contextlib.suppress(Exception):
                bus.close()


#: the checks, by method name: what :func:`check_bus` runs
CHECKS = tuple(name for name in vars(BusConformance) if name.startswith("test_"))


def check_bus(
    factory: Callable[[int], contextlib.AbstractContextManager[list[Bus]]],
    settle: Callable[[], None] | None = None,
) -> None:
    """Run every check on the buses ``factory(n)`` yields; AssertionError at the first failure.

    ``factory(n)`` is what :meth:`BusConformance.buses` would be.

    ``settle`` (no argument) is called where :meth:`BusConformance.settle` would be.
    """

    class _Suite(BusConformance):
        def buses(self, n: int) -> contextlib.AbstractContextManager[list[Bus]]:
            return factory(n)

        def settle(self) -> None:
            if settle is not None:
                settle()

    suite = _Suite()
    for name in CHECKS:
        getattr(suite, name)()

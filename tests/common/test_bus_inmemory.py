"""The in-memory bus passes the bus conformance suite, plus its hook behaviour.

Also the suite's entry point outside pytest, ``check_bus``, on a good and a broken bus.
"""

from __future__ import annotations

import contextlib

import pytest

from common.transport.bus import ForwardingBus, InMemoryHub, key_matches
from common.transport.conformance import CHECKS, BusConformance, check_bus, closing_all


@contextlib.contextmanager
def hub_buses(n: int, wrap=lambda bus: bus):
    """``n`` buses on one new hub (each passed through ``wrap``), closed on exit."""
    hub = InMemoryHub()
    with closing_all([wrap(hub.bus(f"n{i}")) for i in range(n)]) as buses:
        yield buses


class TestInMemoryBus(BusConformance):
    def buses(self, n: int):
        return hub_buses(n)


class _SilentOnceClosed(ForwardingBus):
    """Broken on purpose: a publish on the closed bus is silently dropped instead of refused."""

    closed = False

    def publish(self, key: str, payload: bytes) -> None:
        if not self.closed:
            self.inner.publish(key, payload)

    def close(self) -> None:
        self.closed = True
        self.inner.close()


def test_check_bus_runs_every_check_outside_pytest() -> None:
    assert len(CHECKS) == 7 and all(name.startswith("test_") for name in CHECKS)
    settled = []
    check_bus(hub_buses, settle=lambda: settled.append(1))
    assert settled  # the checks that subscribe let the bus settle


def test_check_bus_fails_a_bus_that_breaks_the_contract() -> None:
    with pytest.raises(AssertionError, match="closed bus did not raise"):
        check_bus(lambda n: hub_buses(n, _SilentOnceClosed))


def test_hooks_can_drop_traffic() -> None:
    hub = InMemoryHub()
    a, b = hub.bus("a"), hub.bus("b")
    inbox = b.subscribe("s/*")
    seen = []
    hub.hooks.append(lambda sender, key, payload: seen.append((sender, key)) or key != "s/2")
    a.publish("s/1", b"1")
    a.publish("s/2", b"2")
    assert [m.key for m in inbox.drain()] == ["s/1"]
    assert seen == [("a", "s/1"), ("a", "s/2")]


def test_key_matching_rules() -> None:
    assert key_matches("a/*/c", "a/b/c")
    assert not key_matches("a/*", "a/b/c")
    assert key_matches("a/**", "a")
    assert key_matches("**", "x/y")
    assert not key_matches("a", "ab")

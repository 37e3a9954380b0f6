"""The in-memory bus passes the bus conformance suite, plus its hook behaviour."""

from __future__ import annotations

import contextlib

from bus_conformance import BusConformance, closing_all

from common.bus import InMemoryHub, key_matches


class TestInMemoryBus(BusConformance):
    @contextlib.contextmanager
    def buses(self, n: int):
        hub = InMemoryHub()
        with closing_all([hub.bus(f"n{i}") for i in range(n)]) as buses:
            yield buses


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

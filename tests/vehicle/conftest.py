"""Fixtures of the vehicle tests: ``launch`` serves a MAVLink vehicle in a thread."""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from sim.vehicle.mavlink_vehicle import Vehicle, VehicleConfig, WallClock
from sim.vehicle.process import client_endpoint
from tests.vehicle.mavlink_helpers import Client, config


@pytest.fixture
def launch() -> Iterator[Callable[..., tuple[Vehicle, Client]]]:
    """Start a vehicle serving in a thread (default: 20x real time) and a client for it."""
    stack = contextlib.ExitStack()

    def _launch(cfg: VehicleConfig | None = None, *, clock: Any = None,
                endpoint: str = "udpin:127.0.0.1:0", key: bytes | None = None,
                greet: bool = True) -> tuple[Vehicle, Client]:
        v = Vehicle(cfg or config(), [endpoint], clock or WallClock(20.0))
        stop = threading.Event()
        thread = threading.Thread(target=v.serve, args=(stop,), daemon=True)
        thread.start()

        def _stop() -> None:
            stop.set()
            thread.join(timeout=5)
            v.close()
            assert not thread.is_alive()

        stack.callback(_stop)
        c = Client(client_endpoint(v.endpoints[0]), key=key)
        stack.callback(c.close)
        if greet:
            c.hello()
            assert c.recv("HEARTBEAT", 3.0) is not None
        return v, c

    try:
        yield _launch
    finally:
        stack.close()

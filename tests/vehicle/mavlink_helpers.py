"""Shared helpers of the MAVLink shim tests: a raw pymavlink ground station and a config.

Used by test_mavlink_vehicle_telemetry.py, test_mavlink_vehicle_commands.py and conftest.py.
"""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Callable
from typing import Any

from common.mavlink import mavutil, ml
from common.mavlink.protocol import CopterMode
from sim.vehicle.mavlink_vehicle import VehicleConfig

SYSID = 7
R = ml  # MAV_RESULT_* names
KEY = hashlib.sha256(b"tde test key").digest()
NAN = math.nan


class Client:
    """A minimal ground station: raw pymavlink, every wait bounded."""

    def __init__(self, endpoint: str, *, key: bytes | None = None, source_system: int = 255):
        self.conn = mavutil.mavlink_connection(endpoint, source_system=source_system,
                                               source_component=190)
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True)
        self.texts: list[str] = []

    def close(self) -> None:
        self.conn.close()

    def hello(self) -> None:
        self.conn.mav.heartbeat_send(ml.MAV_TYPE_GCS, ml.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def drain(self) -> None:
        self.texts.clear()
        while self.conn.recv_match(blocking=False) is not None:
            pass

    def recv(self, mtype: str | list[str], timeout: float = 2.0,
             cond: Callable[[Any], bool] | None = None) -> Any | None:
        """The next ``mtype`` message from the vehicle matching ``cond`` (STATUSTEXTs that
        go by are kept in ``texts``)."""
        types = {mtype} if isinstance(mtype, str) else set(mtype)
        deadline = time.monotonic() + timeout
        while (remaining := deadline - time.monotonic()) > 0:
            m = self.conn.recv_match(blocking=True, timeout=remaining)
            if m is None or m.get_srcSystem() != SYSID:
                continue
            if m.get_type() == "STATUSTEXT":
                self.texts.append(m.text)
            if m.get_type() in types and (cond is None or cond(m)):
                return m
        return None

    def command(self, command: int, *params: float, system: int = SYSID, comp: int = 0,
                conf: int = 0, timeout: float = 2.0) -> Any | None:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.drain()  # a full socket buffer would drop the ack
        self.conn.mav.command_long_send(system, comp, command, conf, *p)
        return self.recv("COMMAND_ACK", timeout, cond=lambda m: m.command == command)

    def result(self, command: int, *params: float, **kw: Any) -> int | None:
        ack = self.command(command, *params, **kw)
        return None if ack is None else ack.result

    def fly(self, alt: float = 10.0) -> None:
        assert self.result(ml.MAV_CMD_DO_SET_MODE, 1, CopterMode.GUIDED) == R.MAV_RESULT_ACCEPTED
        assert self.result(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1) == R.MAV_RESULT_ACCEPTED
        assert self.result(ml.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt) == R.MAV_RESULT_ACCEPTED

    def wait_altitude(self, alt: float, timeout: float = 5.0) -> Any | None:
        """The first GLOBAL_POSITION_INT once the vehicle rests at ``alt`` m (a reached
        vehicle reports exactly its target; a sample within a few mm may still be short)."""
        lpn = self.recv("LOCAL_POSITION_NED", timeout, cond=lambda m: m.z == -alt)
        if lpn is None:
            return None
        return self.recv("GLOBAL_POSITION_INT", 2.0,
                         cond=lambda m: m.time_boot_ms >= lpn.time_boot_ms)


def config(**kw: Any) -> VehicleConfig:
    kw.setdefault("failsafe_timeout_s", None)
    return VehicleConfig(sysid=SYSID, **kw)

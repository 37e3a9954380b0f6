"""A real ground station (MAVProxy, headless) attaches to the simulated vehicle.

Needs ``mavproxy.py`` next to the interpreter (``pip install --no-deps mavproxy pyserial``).
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from common.mavlink import mavutil
from common.mavlink.geo import GeoFrame
from sensor.vehicle_link import VehicleLink
from sim.vehicle.process import free_udp_port, start_vehicle

MAVPROXY = Path(sys.executable).parent / "mavproxy.py"
pytestmark = [
    pytest.mark.mavlink,
    pytest.mark.system,
    pytest.mark.skipif(not MAVPROXY.exists(), reason="mavproxy.py is not installed"),
]


class MavProxy:
    """MAVProxy as a subprocess: lines it prints are collected; commands go to its stdin."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, str(MAVPROXY), "--no-state", "--default-modules=", *args],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            env=dict(os.environ, PYTHONUNBUFFERED="1"), text=True)
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._cond:
                self.lines.append(line.rstrip())
                self._cond.notify_all()

    def wait_for(self, text: str, timeout: float = 10.0) -> str:
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for line in self.lines:
                    if text in line:
                        return line
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise AssertionError(f"MAVProxy never printed {text!r}; it printed:\n"
                                         + "\n".join(self.lines))
                self._cond.wait(remaining)

    def send(self, line: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        for stream in (self.proc.stdin, self.proc.stdout):
            if stream is not None:
                stream.close()
        self._reader.join(timeout=5)


def _relayed(listener: Any, cond: Any, timeout: float) -> Any | None:
    deadline = time.monotonic() + timeout
    while (remaining := deadline - time.monotonic()) > 0:
        m = listener.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=remaining)
        if m is not None and cond(m):
            return m
    return None


def test_mavproxy_detects_arms_and_takes_off_the_vehicle() -> None:
    out_port = free_udp_port()
    listener = mavutil.mavlink_connection(f"udpin:127.0.0.1:{out_port}")
    vp = start_vehicle(sysid=1, extra_args=["--speedup", "5"])
    mp = MavProxy(f"--master={vp.endpoint}", f"--out=udpout:127.0.0.1:{out_port}")
    try:
        mp.wait_for("Detected vehicle 1:1", 20.0)
        on_ground = _relayed(listener, lambda m: True, 5.0)  # MAVProxy relays telemetry
        assert on_ground is not None and on_ground.relative_alt == 0
        for module in ("mode", "arm", "cmdlong"):
            mp.send(f"module load {module}")
            mp.wait_for(f"Loaded module {module}")
        mp.send("mode GUIDED")
        mp.wait_for("DO_SET_MODE: ACCEPTED")
        mp.wait_for("Mode GUIDED")
        mp.send("arm throttle")
        mp.wait_for("COMPONENT_ARM_DISARM: ACCEPTED")
        mp.send("takeoff 10")
        mp.wait_for("NAV_TAKEOFF: ACCEPTED")
        climbing = _relayed(listener, lambda m: 1000 < m.relative_alt < 9000, 10.0)
        at_alt = _relayed(listener, lambda m: abs(m.relative_alt - 10_000) <= 10, 10.0)
        assert climbing is not None and at_alt is not None
        assert at_alt.time_boot_ms > climbing.time_boot_ms > on_ground.time_boot_ms
    finally:
        mp.stop()
        vp.stop()
        listener.close()


def test_mavproxy_watches_a_drone_the_sensor_is_flying() -> None:
    """The documented way to watch a mission: a ground station joins the vehicle's
    endpoint as a second client while the Sensor's link flies it."""
    geo = GeoFrame()
    out_port = free_udp_port()
    listener = mavutil.mavlink_connection(f"udpin:127.0.0.1:{out_port}")
    vp = start_vehicle(sysid=2, extra_args=["--speedup", "10"])
    mp = None
    try:
        with VehicleLink(vp.endpoint, sysid=2, geo=geo) as link:
            assert link.start_flight(10.0).reached
            mp = MavProxy(f"--master={vp.endpoint}", f"--out=udpout:127.0.0.1:{out_port}",
                          "--daemon")
            mp.wait_for("Detected vehicle 2:1", 20.0)
            lat, lon = (round(x * 1e7) for x in geo.cell_to_latlon((3, 4)))
            assert link.goto_cell((3, 4), timeout=30.0).reached
            seen = _relayed(listener, lambda m: abs(m.lat - lat) <= 1 and abs(m.lon - lon) <= 1,
                            5.0)
            assert seen is not None and seen.get_srcSystem() == 2
            assert link.land().reached
    finally:
        if mp is not None:
            mp.stop()
        vp.stop()
        listener.close()


def test_mavproxy_lists_the_empty_mission_and_sees_a_healthy_fence(tmp_path) -> None:
    """``wp list`` gets MISSION_COUNT 0 (it used to wait forever); the fence module sees
    the geofence present, enabled and healthy (it used to say "fence breach"); an upload
    is refused with a STATUSTEXT of 95 characters that MAVProxy shows whole (chunked)."""
    mission = tmp_path / "mission.txt"
    mission.write_text("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t33.7756\t-84.3963\t290\t1\n"
                       "1\t0\t3\t16\t0\t0\t0\t0\t33.7755\t-84.3963\t10\t1\n")
    vp = start_vehicle(sysid=1, extra_args=["--speedup", "5"])
    mp = MavProxy(f"--master={vp.endpoint}")
    try:
        mp.wait_for("Detected vehicle 1:1", 20.0)
        for module in ("wp", "fence"):
            mp.send(f"module load {module}")
            mp.wait_for(f"Loaded module {module}")
        mp.wait_for("fence enabled")
        mp.send("wp list")
        mp.wait_for("Requesting 0 waypoints")
        time.sleep(1.0)  # a few more SYS_STATUS
        assert not any("fence breach" in line for line in mp.lines), mp.lines
        mp.send(f"wp load {mission}")
        line = mp.wait_for("Missions are not supported")
        # one line, the whole text (the first chunk is padded to end at a word)
        assert " ".join(line.split()).endswith("Missions are not supported: fly GUIDED "
                                               "targets (DO_REPOSITION, "
                                               "SET_POSITION_TARGET_LOCAL_NED)"), line
    finally:
        mp.stop()
        vp.stop()

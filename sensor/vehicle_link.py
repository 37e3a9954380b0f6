"""The Sensor's MAVLink 2 client: fly one (simulated or real) copter cell by cell.

:class:`VehicleLink` sets GUIDED, arms, takes off and flies each round's target cell as one
setpoint; where the vehicle *is* always comes from its telemetry, never from the command
(:mod:`sensor.vehicle_telemetry`). A command refused or unanswered raises; a missed move is
data, a :class:`MoveResult`. Move timeouts are in vehicle seconds, so a mission behaves the
same at any speed-up, and ``lockstep=True`` makes it deterministic. The API:
``docs/vehicle.md``, "The Sensor's client".
"""

from __future__ import annotations

import collections
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

from common.grid import Cell
from common.mavlink import mavutil, ml
from common.mavlink.endpoints import VehicleError, check_endpoint
from common.mavlink.geo import GeoFrame
from common.mavlink.protocol import MAV_CMD_TDE_STEP, CopterMode
from sensor import vehicle_telemetry as vt
from sensor.vehicle_results import (
    CommandRejectedError,
    CommandTimeoutError,
    HeartbeatTimeoutError,
    HomeMismatchError,
    MoveOutcome,
    MoveResult,
    TelemetryLostError,
    VehicleLinkError,
    VehicleTelemetry,
    signing_hint,
)

log = logging.getLogger("tde.sensor.vehicle")


class VehicleLink:
    """A MAVLink 2 client for one vehicle.

    Every command waits for its COMMAND_ACK (``ack_timeout`` wall seconds per attempt,
    ``retries`` resends with ``confirmation`` counting up) and raises
    :class:`CommandTimeoutError` or :class:`CommandRejectedError`; a move refused, timed
    out or cut off is a :class:`MoveResult` (its :class:`MoveOutcome`, the cell the
    telemetry gives, the elapsed vehicle time). Positions come from LOCAL_POSITION_NED,
    else GLOBAL_POSITION_INT. Move timeouts and ``elapsed`` are vehicle seconds (from
    ``time_boot_ms``); with ``lockstep=True`` the link drives the vehicle's clock
    (``MAV_CMD_TDE_STEP``, ``lockstep_step_s`` per request). A background thread sends a
    GCS HEARTBEAT every ``heartbeat_period`` wall seconds, so the vehicle's failsafe stays
    quiet while the Sensor computes.
    """

    def __init__(self, endpoint: str, *, sysid: int, geo: GeoFrame, compid: int = 1,
                 source_system: int = 255, source_component: int = 190,
                 ack_timeout: float = 1.0, retries: int = 2, telemetry_timeout: float = 3.0,
                 heartbeat_period: float | None = 1.0, lockstep: bool = False,
                 lockstep_step_s: float = 0.2, signing_key: bytes | None = None,
                 arrive_tol_m: float | None = None,
                 message_hook: Callable[[Any], None] | None = None) -> None:
        self.endpoint, self.sysid, self.compid, self.geo = endpoint, sysid, compid, geo
        self.source = (source_system, source_component)
        self.ack_timeout, self.retries = ack_timeout, retries
        self.telemetry_timeout, self.heartbeat_period = telemetry_timeout, heartbeat_period
        self.lockstep, self.lockstep_step_s = lockstep, lockstep_step_s
        self.signing_key = signing_key
        self.arrive_tol_m = arrive_tol_m if arrive_tol_m is not None else min(
            0.5, 0.1 * geo.cell_size_m)
        self.message_hook = message_hook
        self.telemetry = VehicleTelemetry()
        self.statustexts: collections.deque[str] = collections.deque(maxlen=100)
        self._texts_heard = 0
        self._vehicle_signs = False
        self._text_chunks = vt.StatusTextAssembler()
        self.bad_packets = 0
        self.altitude_m: float | None = None
        self._acks: collections.deque[Any] = collections.deque()
        self._home: Any = None
        self._conn: Any = None
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._beat: threading.Thread | None = None
        self._step_counter = 0

    # -- connection ---------------------------------------------------------------------------
    def connect(self) -> None:
        """Open the endpoint (``SCHEME:HOST:PORT``, checked first: VehicleLinkError naming
        it) and start the GCS heartbeat thread."""
        try:
            check_endpoint(self.endpoint)
        except VehicleError as e:
            raise VehicleLinkError(f"cannot open: {e}") from None
        self._stop.clear()
        try:
            self._conn = mavutil.mavlink_connection(
                self.endpoint, source_system=self.source[0], source_component=self.source[1],
                autoreconnect=True)
        except (OSError, ValueError, OverflowError) as e:
            raise VehicleLinkError(f"endpoint {self.endpoint!r}: cannot open: {e}") from None
        if self.signing_key is not None:
            self._conn.setup_signing(self.signing_key, sign_outgoing=True,
                                     allow_unsigned_callback=None)
        if self.heartbeat_period:
            self._beat = threading.Thread(target=self._heartbeat_loop, daemon=True,
                                          name=f"gcs-heartbeat-{self.sysid}")
            self._beat.start()

    def close(self) -> None:
        self._stop.set()
        if self._beat is not None:
            self._beat.join(timeout=5)
            self._beat = None
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def __enter__(self) -> VehicleLink:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _send(self, fn: Callable[[Any], None]) -> None:
        if self._conn is None:
            raise VehicleLinkError("link not connected: call connect() first")
        with self._send_lock:
            fn(self._conn.mav)

    def _send_heartbeat(self) -> None:
        self._send(lambda mav: mav.heartbeat_send(
            ml.MAV_TYPE_GCS, ml.MAV_AUTOPILOT_INVALID, 0, 0, ml.MAV_STATE_ACTIVE))

    def _heartbeat_loop(self) -> None:
        while not self._stop.wait(self.heartbeat_period or 1.0):
            try:
                self._send_heartbeat()
            except (OSError, VehicleLinkError):
                return

    # -- receiving ------------------------------------------------------------------------------
    def _recv(self, timeout: float) -> Any | None:
        if self._conn is None:
            raise VehicleLinkError("link not connected: call connect() first")
        if timeout > 0:
            msg = self._conn.recv_match(blocking=True, timeout=timeout)
        else:  # pymavlink returns at once, unread, when given timeout=0
            msg = self._conn.recv_match(blocking=False)
        if msg is not None:
            self._absorb(msg)
        return msg

    def drain(self) -> None:
        """Handle every message already waiting (so the telemetry is the latest)."""
        for _ in range(10_000):
            if self._recv(0.0) is None:
                return

    def _absorb(self, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self.bad_packets += 1
            return
        if (msg.get_srcSystem(), msg.get_srcComponent()) != (self.sysid, self.compid):
            return
        self._vehicle_signs |= bool(msg.get_header().incompat_flags & ml.MAVLINK_IFLAG_SIGNED)
        if self.message_hook is not None:
            self.message_hook(msg)
        if vt.absorb_telemetry(self.telemetry, msg, time.monotonic()):
            return
        if mtype == "COMMAND_ACK" and msg.target_system in (0, self.source[0]) \
                and msg.target_component in (0, self.source[1]):
            self._acks.append(msg)  # not the acks of another ground station's commands
        elif mtype == "HOME_POSITION":
            self._home = msg
        elif mtype == "STATUSTEXT":
            text = self._text_chunks.add(msg)
            if text is not None:
                self.statustexts.append(text)
                self._texts_heard += 1
                log.info("vehicle %d: %s", self.sysid, text)

    # -- commands ------------------------------------------------------------------------------
    def wait_heartbeat(self, timeout: float = 10.0) -> None:
        """Wait (wall seconds) for the vehicle's HEARTBEAT, asking for one every 0.5 s."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self._send_heartbeat()
            self._send(lambda mav: mav.command_long_send(
                self.sysid, self.compid, ml.MAV_CMD_REQUEST_MESSAGE, 0,
                ml.MAVLINK_MSG_ID_HEARTBEAT, 0, 0, 0, 0, 0, 0))
            retry_at = min(deadline, time.monotonic() + 0.5)
            while time.monotonic() < retry_at:
                msg = self._recv(retry_at - time.monotonic())
                if msg is not None and msg.get_type() == "HEARTBEAT" and (
                        msg.get_srcSystem(), msg.get_srcComponent()) == (self.sysid, self.compid):
                    return
        raise HeartbeatTimeoutError(
            f"no HEARTBEAT from vehicle {self.sysid} on {self.endpoint} within {timeout:g} s"
            + self._signing_hint(silent=True))

    def _wait_ack(self, command: int, timeout: float) -> Any | None:
        deadline = time.monotonic() + timeout
        while True:
            while self._acks:
                ack = self._acks.popleft()
                if ack.command != command:
                    continue
                if ack.result == ml.MAV_RESULT_IN_PROGRESS:
                    deadline = time.monotonic() + timeout
                    continue
                return ack
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            self._recv(remaining)

    def command(self, command: int, *params: float, int_frame: int | None = None) -> Any:
        """Send a COMMAND_LONG (or a COMMAND_INT when ``int_frame`` is given, params 5/6 as
        the integer x/y) and return its ACCEPTED COMMAND_ACK; raises on refusal/timeout."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.drain()
        self._acks.clear()
        texts_before = self._texts_heard
        for attempt in range(self.retries + 1):
            if int_frame is None:
                self._send(lambda mav, a=attempt: mav.command_long_send(
                    self.sysid, self.compid, command, a, *p))
            else:
                self._send(lambda mav: mav.command_int_send(
                    self.sysid, self.compid, int_frame, command, 0, 0, p[0], p[1], p[2], p[3],
                    int(p[4]), int(p[5]), p[6]))
            ack = self._wait_ack(command, self.ack_timeout)
            if ack is None:
                continue
            if ack.result != ml.MAV_RESULT_ACCEPTED:
                text = self.statustexts[-1] if self._texts_heard > texts_before else ""
                raise CommandRejectedError(command, ack.result, text)
            return ack
        raise CommandTimeoutError(command, self.retries + 1, self._signing_hint(silent=False))

    def _signing_hint(self, *, silent: bool) -> str:
        return signing_hint(have_key=self.signing_key is not None, bad_packets=self.bad_packets,
                            vehicle_signs=self._vehicle_signs, silent=silent)

    def set_mode_guided(self) -> None:
        self.command(ml.MAV_CMD_DO_SET_MODE, ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                     CopterMode.GUIDED)

    def arm(self) -> None:
        self.command(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def advance(self, seconds: float) -> int:
        """Lockstep only: let the vehicle fly ``seconds`` of simulated time; returns its
        ``time_boot_ms``. param2 numbers the requests, so a retry is never run twice."""
        self._step_counter += 1
        ack = self.command(MAV_CMD_TDE_STEP, seconds, self._step_counter)
        self.telemetry.time_boot_ms = max(self.telemetry.time_boot_ms, ack.result_param2)
        self.drain()
        return ack.result_param2

    def check_home(self, timeout: float = 2.0) -> None:
        """Ask for HOME_POSITION and check it is the GeoFrame's home (to ~1 cm)."""
        self._home = None
        self.command(ml.MAV_CMD_GET_HOME_POSITION)
        deadline = time.monotonic() + timeout
        while self._home is None and time.monotonic() < deadline:
            self._recv(deadline - time.monotonic())
        if self._home is None:
            raise VehicleLinkError(f"vehicle {self.sysid} sent no HOME_POSITION")
        lat, lon = self._home.latitude * 1e-7, self._home.longitude * 1e-7
        if abs(lat - self.geo.home_lat_deg) > 1e-7 or abs(lon - self.geo.home_lon_deg) > 1e-7:
            raise HomeMismatchError(
                f"vehicle {self.sysid} home is ({lat:.7f}, {lon:.7f}), the map expects "
                f"({self.geo.home_lat_deg}, {self.geo.home_lon_deg})")

    # -- telemetry -------------------------------------------------------------------------------
    def _latest_ned(self) -> tuple[float, float, float] | None:
        return vt.latest_ned(self.telemetry, self.geo)

    def position_ned(self) -> tuple[float, float, float]:
        """Where the vehicle is now (NED, m): LOCAL_POSITION_NED, else GLOBAL_POSITION_INT.

        In real time the link first reads what is queued and then waits (up to
        ``telemetry_timeout``) for one sample sent after that, because a socket buffer that
        filled while the Sensor computed holds old samples. Raises TelemetryLostError."""
        self.drain()
        if not self.lockstep:
            seen = self.telemetry.position_samples
            deadline = time.monotonic() + self.telemetry_timeout
            while self.telemetry.position_samples == seen and time.monotonic() < deadline:
                self._recv(deadline - time.monotonic())
            if self.telemetry.position_samples == seen:
                raise TelemetryLostError(f"no fresh position from vehicle {self.sysid} within "
                                         f"{self.telemetry_timeout:g} s")
        ned = self._latest_ned()
        if ned is None:
            raise TelemetryLostError(f"no position telemetry from vehicle {self.sysid} yet")
        return ned

    def position_cell(self) -> Cell:
        """The cell the vehicle's telemetry puts it in now (see :meth:`position_ned`)."""
        n, e, _ = self.position_ned()
        return self.geo.ned_to_cell(n, e)

    def wait_position(self, timeout: float = 5.0) -> tuple[float, float, float]:
        """Wait (wall seconds; lockstep: stepping the vehicle) for a first position sample."""
        deadline = time.monotonic() + timeout
        while self._latest_ned() is None:
            if time.monotonic() >= deadline:
                raise TelemetryLostError(f"no position telemetry from vehicle {self.sysid} "
                                         f"within {timeout:g} s")
            if self.lockstep:
                self.advance(self.lockstep_step_s)
            else:
                self._recv(deadline - time.monotonic())
        return self._latest_ned()  # type: ignore[return-value]

    # -- moves ------------------------------------------------------------------------------------
    def _wait_settled(self, target: vt.Target, cell: Cell, timeout: float, after: int,
                      start_ms: int) -> MoveResult:
        def result(outcome: MoveOutcome, detail: str = "") -> MoveResult:
            elapsed = max(0, self.telemetry.time_boot_ms - start_ms) / 1000.0
            now = vt.latest_cell(self.telemetry, self.geo)
            return MoveResult(outcome, cell, now, elapsed, detail)

        while True:
            if vt.settled(self.telemetry, target, after, self.arrive_tol_m):
                return result(MoveOutcome.REACHED)
            if (self.telemetry.time_boot_ms - start_ms) / 1000.0 >= timeout:
                return result(MoveOutcome.TIMEOUT, f"not there after {timeout:g} s")
            if self.lockstep:
                try:
                    self.advance(self.lockstep_step_s)
                except CommandTimeoutError as e:
                    return result(MoveOutcome.LINK_LOST, str(e))
                continue
            self._recv(0.1)
            if time.monotonic() - self.telemetry.last_position_wall > self.telemetry_timeout:
                return result(MoveOutcome.LINK_LOST,
                              f"no position telemetry for {self.telemetry_timeout:g} s")

    def _move(self, cell: Cell, target: vt.Target, timeout: float,
              send: Callable[[], Any]) -> MoveResult:
        self.drain()
        start_ms = self.telemetry.time_boot_ms
        try:
            send()
        except (CommandRejectedError, CommandTimeoutError) as e:
            outcome = MoveOutcome.REFUSED if isinstance(e, CommandRejectedError) \
                else MoveOutcome.LINK_LOST
            return MoveResult(outcome, cell, vt.latest_cell(self.telemetry, self.geo), 0.0, str(e))
        return self._wait_settled(target, cell, timeout, self.telemetry.position_samples,
                                  start_ms)

    def takeoff(self, alt_m: float, timeout: float = 60.0) -> MoveResult:
        """Take off to ``alt_m`` above home; wait (vehicle seconds) until it hovers there."""
        n, e, _ = self.wait_position()
        self.altitude_m = float(alt_m)
        return self._move(self.geo.ned_to_cell(n, e), (None, None, -float(alt_m)), timeout,
                          lambda: self.command(ml.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m))

    def goto_cell(self, cell: Cell, timeout: float = 30.0) -> MoveResult:
        """Fly to the centre of ``cell`` at the takeoff altitude; wait (vehicle seconds).

        Any cell (``sensor_speed`` s cells away is one setpoint): ``MAV_CMD_DO_REPOSITION``
        as COMMAND_INT, frame GLOBAL_RELATIVE_ALT_INT, at the cell centre's
        latitude/longitude from :class:`~common.mavlink.geo.GeoFrame`.

        On TIMEOUT the vehicle keeps flying towards ``cell`` until the next command."""
        _, _, d = self.wait_position()
        alt = self.altitude_m if self.altitude_m is not None else -d
        lat, lon = self.geo.cell_to_latlon(cell)
        tn, te = self.geo.cell_to_ned(cell)
        return self._move(cell, (tn, te, -alt), timeout, lambda: self.command(
            ml.MAV_CMD_DO_REPOSITION, -1, ml.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, math.nan,
            round(lat * 1e7), round(lon * 1e7), alt,
            int_frame=ml.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT))

    def land(self, timeout: float = 120.0) -> MoveResult:
        """Land where the vehicle is; wait (vehicle seconds) until it rests on the ground."""
        n, e, _ = self.wait_position()
        return self._move(self.geo.ned_to_cell(n, e), (None, None, 0.0), timeout,
                          lambda: self.command(ml.MAV_CMD_NAV_LAND))

    def start_flight(self, alt_m: float, *, heartbeat_timeout: float = 10.0,
                     takeoff_timeout: float = 60.0) -> MoveResult:
        """The Sensor's start-up: heartbeat, home check, GUIDED, arm, take off."""
        self.wait_heartbeat(heartbeat_timeout)
        self.check_home()
        self.set_mode_guided()
        self.arm()
        return self.takeoff(alt_m, takeoff_timeout)

"""A simulated multicopter behind a MAVLink 2 shim, speaking like ArduPilot Copter SITL.

The flight is :mod:`sim.vehicle.kinematics` (pure); this module turns MAVLink messages into
its transitions, streams telemetry and keeps time, in real time with a speed-up or in
lockstep (time moves only on ``MAV_CMD_TDE_STEP``; no failsafe then). Re-exported here:
the clocks (:mod:`sim.vehicle.clocks`), the endpoint openers (:mod:`sim.vehicle.links`),
:class:`VehicleConfig` (:mod:`sim.vehicle.config`), :class:`VehicleStats`
(:mod:`sim.vehicle.vehicle_view`), and :func:`check_endpoint`,
:func:`signing_key_from_text`, :class:`VehicleError` (:mod:`common.mavlink.endpoints`).
The message set, time and the failsafe: ``docs/vehicle.md``.
"""

from __future__ import annotations

import contextlib
import logging
import math
import select
import struct
import time
from collections.abc import Callable
from typing import Any

from common.mavlink import mavutil, ml
from common.mavlink.endpoints import ENDPOINT_SCHEMES as ENDPOINT_SCHEMES  # re-exported
from common.mavlink.endpoints import VehicleError
from common.mavlink.endpoints import check_endpoint as check_endpoint  # re-exported
from common.mavlink.endpoints import signing_key_from_text as signing_key_from_text  # re-exported
from common.mavlink.protocol import MAV_CMD_TDE_STEP as MAV_CMD_TDE_STEP  # re-exported
from sim.vehicle import kinematics as kin
from sim.vehicle.clocks import Clock as Clock  # re-exported
from sim.vehicle.clocks import ManualClock as ManualClock  # re-exported
from sim.vehicle.clocks import WallClock
from sim.vehicle.commands import CommandHandler
from sim.vehicle.config import VehicleConfig
from sim.vehicle.links import bound_endpoint as bound_endpoint  # re-exported
from sim.vehicle.links import open_link as open_link  # re-exported
from sim.vehicle.links import reap_closed_tcp, recv_from
from sim.vehicle.telemetry import (
    GLOBAL_POSITION_INT,
    HEARTBEAT,
    Telemetry,
    statustext_chunks,
)
from sim.vehicle.vehicle_view import VehicleStats as VehicleStats  # re-exported

log = logging.getLogger("tde.vehicle")

#: MAVLink's ``time_boot_ms`` fields are uint32: they wrap every 2^32 ms (49.7 days), as
#: ArduPilot's ``millis()`` does.
TIME_BOOT_WRAP_MS = 2**32
#: What pymavlink raises for a value that does not fit its field (never fatal).
ENCODING_ERRORS = (struct.error, OverflowError, ValueError, TypeError, ml.MAVError)
#: Bounds of the work of one real-time :meth:`Vehicle.service` call: physics steps and wall
#: seconds (the stop event and the deadline are checked every CHECK_EVERY_STEPS steps).
MAX_STEPS_PER_SERVICE = 20_000
SERVICE_BUDGET_S = 0.04
CHECK_EVERY_STEPS = 64
#: Lag (in wall seconds' worth of simulated time) past which the vehicle warns, once.
LAG_WARN_WALL_S = 1.0
#: Wall seconds without a command after which a stepped lockstep vehicle (its Sensor done,
#: or waiting) keeps sending HEARTBEAT and GLOBAL_POSITION_INT at ``heartbeat_hz``.
KEEPALIVE_IDLE_S = 2.0
IDLE_TEXT = "Lockstep idle: heartbeat and position go on"  # one STATUSTEXT


# -- the vehicle -------------------------------------------------------------------------


class Vehicle:
    """One simulated copter serving one or more MAVLink endpoints.

    Telemetry goes to every endpoint; each COMMAND_ACK goes back on the endpoint the
    command came in on. Drive it with :meth:`serve` (a loop until ``stop`` is set) or,
    in tests, step by step with :meth:`handle_incoming` and :meth:`advance_to`."""

    def __init__(self, config: VehicleConfig, endpoints: list[str], clock: Clock | None = None):
        if not endpoints:
            raise VehicleError("a vehicle needs at least one MAVLink endpoint")
        self.config = config
        self.clock: Clock = clock if clock is not None else WallClock()
        self.state = kin.CopterState()
        self.stats = VehicleStats()
        self.steps = 0
        self._last_heard = self.clock.now()
        self._handler_errors_logged: set[str] = set()
        self._stop: Any = None
        self._lag_warned = False
        self._statustext_id = 0
        self.sender: Any = None  # the address of the message being handled (UDP)
        self._last_command = self._last_keepalive = time.monotonic()
        self._idle_said = False
        self.links: list[Any] = []
        try:
            for i, ep in enumerate(endpoints):
                self.links.append(open_link(ep, sysid=config.sysid, compid=config.compid,
                                            signing_key=config.signing_key, link_id=i))
        except VehicleError:
            self.close()
            raise
        self.endpoints = [bound_endpoint(c, ep)
                          for c, ep in zip(self.links, endpoints, strict=True)]
        self.telemetry = Telemetry(self)
        self.commands = CommandHandler(self)

    # -- time ---------------------------------------------------------------------------
    @property
    def sim_time_s(self) -> float:
        return self.steps * self.config.physics_dt_s

    @property
    def time_boot_ms(self) -> int:
        """Simulated milliseconds since start, modulo :data:`TIME_BOOT_WRAP_MS` (uint32)."""
        return round(self.steps * self.config.physics_dt_s * 1000.0) % TIME_BOOT_WRAP_MS

    def advance_steps(self, n: int, *, deadline: float | None = None) -> int:
        """Integrate up to ``n`` physics steps, sending the telemetry due on each; returns
        the number done. Stops early once the ``stop`` event of :meth:`serve` is set or,
        when given, the wall ``deadline`` (``time.monotonic()``) has passed (both checked
        every :data:`CHECK_EVERY_STEPS` steps)."""
        dt = self.config.physics_dt_s
        for i in range(n):
            if i % CHECK_EVERY_STEPS == 0 and i and self._should_pause(deadline):
                return i
            was_armed = self.state.armed
            self.state = kin.step(self.state, self.config.limits, dt)
            self.steps += 1
            if was_armed and not self.state.armed:
                self.statustext(ml.MAV_SEVERITY_INFO, "Landed, disarmed")
            self.telemetry.send_due(self.steps)
        return n

    def _should_pause(self, deadline: float | None) -> bool:
        if self._stop is not None and self._stop.is_set():
            return True
        return deadline is not None and time.monotonic() >= deadline

    def steps_due(self, sim_time_s: float) -> int:
        """Whole physics steps between the vehicle's clock and ``sim_time_s`` (>= 0)."""
        return max(0, math.floor(sim_time_s / self.config.physics_dt_s + 1e-9) - self.steps)

    def advance_to(self, sim_time_s: float) -> None:
        """Integrate every whole step up to ``sim_time_s`` (real-time mode; unbounded, for
        tests: :meth:`service` bounds its work)."""
        self.advance_steps(self.steps_due(sim_time_s))

    # -- receiving ------------------------------------------------------------------------
    def wait_input(self, timeout_s: float) -> None:
        """Block until a link is readable or ``timeout_s`` wall seconds pass."""
        fds = [c.fd for c in self.links if c.fd is not None]
        if fds and timeout_s > 0:
            select.select(fds, [], [], timeout_s)

    def handle_incoming(self, max_messages: int = 1000) -> int:
        """Read and handle every message waiting on every link (non-blocking)."""
        handled = 0
        for conn in self.links:
            reap_closed_tcp(conn)
            for msg, sender in self._read(conn, max_messages):
                handled += 1
                self.sender = sender  # where this message's answers go (links.only_to)
                self._dispatch(conn, msg)
        self.sender = None
        return handled

    def _read(self, conn: Any, max_messages: int) -> list[tuple[Any, Any]]:
        """Messages waiting on ``conn``, each with its sender's address (UDP; else None).
        A UDP datagram is parsed on its own: bytes left over are a truncated packet and are
        dropped, so they cannot swallow the start of the next datagram (pymavlink would keep
        them in the parser)."""
        out: list[tuple[Any, Any]] = []
        udp = isinstance(conn, mavutil.mavudp)
        parser = conn.mav
        while len(out) < max_messages:
            try:
                if not udp:
                    msg = conn.recv_msg()
                    if msg is None:
                        break
                    out.append((msg, None))
                    continue
                data, sender = recv_from(conn)
                if not data:
                    break
                out.extend((m, sender) for m in parser.parse_buffer(bytearray(data)) or [])
            except (OSError, ml.MAVError, ValueError) as e:
                self.stats.malformed += 1
                log.debug("receive error: %s", e)
                if not udp:
                    break
            if udp and parser.buf_len() > 0:
                parser.buf, parser.buf_index = bytearray(), 0
                parser.expected_length = ml.HEADER_LEN_V1 + 2
                self.stats.malformed += 1
        return out

    def _dispatch(self, conn: Any, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            if "signature" in str(getattr(msg, "reason", "")).lower():
                self.stats.bad_signature += 1
            else:
                self.stats.malformed += 1
            return
        if (msg.get_srcSystem(), msg.get_srcComponent()) == (self.config.sysid, self.config.compid):
            return  # our own echo
        self.stats.messages += 1
        self._heard()
        if mtype in ("COMMAND_LONG", "COMMAND_INT"):
            self._last_command = time.monotonic()
        try:
            self.commands.dispatch(conn, msg)
        except ENCODING_ERRORS as e:
            self.stats.handler_errors += 1
            if mtype not in self._handler_errors_logged:  # a flood must not flood the log
                self._handler_errors_logged.add(mtype)
                log.warning("could not handle %s (further failures are only counted in "
                            "stats.handler_errors): %s", mtype, e)

    def _heard(self) -> None:
        self._last_heard = self.clock.now()
        if self.state.failsafe:
            self.state = kin.clear_failsafe(self.state)
            self.statustext(ml.MAV_SEVERITY_NOTICE, "Controller link regained")

    def check_failsafe(self) -> None:
        """Enter the failsafe if armed and silent for ``failsafe_timeout_s`` wall seconds."""
        timeout = self.config.failsafe_timeout_s
        if timeout is None or self.config.lockstep or self.state.failsafe or not self.state.armed:
            return
        silent_wall_s = (self.clock.now() - self._last_heard) / self.clock.factor
        if silent_wall_s >= timeout:
            self.state = kin.enter_failsafe(self.state)
            self.stats.failsafes += 1
            mode = self.state.mode
            action = f"continuing {mode.name}" if self.state.airborne \
                and mode in kin.FAILSAFE_CONTINUES else "holding"
            self.statustext(ml.MAV_SEVERITY_CRITICAL,
                            f"Failsafe: no controller for {timeout:g}s, {action}")
            log.warning("failsafe: controller silent for %.1f s, %s", silent_wall_s, action)

    # -- serving ---------------------------------------------------------------------------
    def service(self, max_wait_s: float = 0.05) -> None:
        """One iteration of the serving loop: wait briefly, handle input, advance time.

        The work is bounded: at most :data:`MAX_STEPS_PER_SERVICE` physics steps and
        about :data:`SERVICE_BUDGET_S` wall seconds per call; steps left over are done by
        the next calls, so input and the stop event are handled at least every ~50 ms
        whatever the speed-up. A vehicle that cannot keep up lets simulated time lag the
        clock and says so once (a warning)."""
        if self.config.lockstep:
            self.wait_input(max_wait_s)
            self.handle_incoming()
            self._keep_alive()
            return
        next_step = (self.steps + 1) * self.config.physics_dt_s
        wait = (next_step - self.clock.now()) / self.clock.factor
        self.wait_input(min(max_wait_s, max(0.0, wait)))
        self.handle_incoming()
        due = self.steps_due(self.clock.now())
        done = self.advance_steps(min(due, MAX_STEPS_PER_SERVICE),
                                  deadline=time.monotonic() + SERVICE_BUDGET_S)
        self._note_lag((due - done) * self.config.physics_dt_s)
        self.check_failsafe()

    def _keep_alive(self) -> None:
        """Lockstep, stepped before and no command for :data:`KEEPALIVE_IDLE_S` wall s:
        HEARTBEAT and GLOBAL_POSITION_INT at ``heartbeat_hz`` in wall time, so a ground
        station does not lose the vehicle once its Sensor is done; said once (STATUSTEXT)."""
        now = time.monotonic()
        if self.steps == 0 or now - self._last_command < KEEPALIVE_IDLE_S:
            return
        if not self._idle_said:
            self._idle_said = True
            self.statustext(ml.MAV_SEVERITY_INFO, IDLE_TEXT)
        if now - self._last_keepalive >= 1.0 / self.config.heartbeat_hz:
            self._last_keepalive = now
            self.telemetry.send(HEARTBEAT)
            self.telemetry.send(GLOBAL_POSITION_INT)

    def _note_lag(self, lag_s: float) -> None:
        """Record how far (simulated s) the physics lags the clock; warn once past
        :data:`LAG_WARN_WALL_S` wall seconds' worth."""
        self.stats.max_lag_s = max(self.stats.max_lag_s, lag_s)
        if not self._lag_warned and lag_s / self.clock.factor > LAG_WARN_WALL_S:
            self._lag_warned = True
            log.warning("simulated time lags the clock by %.1f s: the vehicle cannot keep up "
                        "with speed-up %g at a %g s physics step (lower --speedup or raise "
                        "--physics-dt)", lag_s, self.clock.factor, self.config.physics_dt_s)

    def serve(self, stop: Any) -> None:
        """Serve until ``stop.is_set()`` (a ``threading.Event`` or alike); a long lockstep
        step also stops when it is set."""
        self._stop = stop
        try:
            while not stop.is_set():
                self.service()
        finally:
            self._stop = None

    def close(self) -> None:
        for conn in self.links:
            with contextlib.suppress(OSError):
                conn.close()
        self.links = []

    # -- sending ---------------------------------------------------------------------------
    def broadcast(self, send: Callable[[Any], None], name: str) -> None:
        """Call ``send(mav)`` for every link's MAVLink encoder (telemetry goes everywhere);
        ``name`` is the message type, for :meth:`send_guarded`."""
        for conn in self.links:
            self.send_guarded(conn.mav, send, name)

    def send_guarded(self, mav: Any, send: Callable[[Any], None], name: str) -> bool:
        """``send(mav)``; a value that does not fit its MAVLink field is never fatal: the
        message is dropped, counted in ``stats.send_errors[name]`` and logged (once per
        message type). False when it was dropped."""
        try:
            send(mav)
        except ENCODING_ERRORS as e:
            self.stats.send_errors[name] += 1
            if self.stats.send_errors[name] == 1:
                log.error("cannot encode %s, dropped (further failures are only counted in "
                          "stats.send_errors): %s", name, e)
            return False
        return True

    def statustext(self, severity: int, text: str) -> None:
        """Send ``text`` to every link: one STATUSTEXT, or MAVLink 2 chunks sharing a
        non-zero ``id`` (:func:`~sim.vehicle.telemetry.statustext_chunks`) when longer
        than 50 characters."""
        chunks = statustext_chunks(text)
        text_id = 0
        if len(chunks) > 1:
            self._statustext_id = self._statustext_id % 65535 + 1  # uint16, never 0
            text_id = self._statustext_id
        for seq, data in enumerate(chunks):
            self.broadcast(lambda mav, d=data, n=seq: mav.statustext_send(severity, d, text_id, n),
                           "STATUSTEXT")

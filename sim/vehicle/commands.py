"""What the simulated vehicle accepts: commands, mode changes, targets, parameter requests.

Every COMMAND_LONG / COMMAND_INT addressed to this vehicle gets exactly one COMMAND_ACK:
ACCEPTED (executed), DENIED (a parameter invalid or out of range), FAILED (valid, but not
possible in the vehicle's state) or UNSUPPORTED (unknown command); DENIED and FAILED also
go out as a STATUSTEXT with the reason. A COMMAND_LONG retry (``confirmation > 0``) of
the sender's last command, same parameters, is acknowledged again without being executed
twice. Commands and results in detail: ``docs/vehicle.md``, "The MAVLink interface"; the
mission protocol is :mod:`sim.vehicle.missions`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from common.mavlink import ml
from common.mavlink.protocol import MAV_CMD_TDE_STEP, MAX_LOCKSTEP_MS
from common.vehicle_limits import MAX_STEP_S
from sim.vehicle import kinematics as kin
from sim.vehicle.links import only_to
from sim.vehicle.missions import MissionProtocol
from sim.vehicle.telemetry import AUTOPILOT_VERSION, HOME_POSITION, Telemetry, vehicle_params
from sim.vehicle.vehicle_view import VehicleView

#: ArduPilot's magic ARM_DISARM param2 that forces a disarm in the air.
FORCE_DISARM_MAGIC = 21196
_RESULT_OF = {kin.RefusalKind.DENIED: ml.MAV_RESULT_DENIED,
              kin.RefusalKind.FAILED: ml.MAV_RESULT_FAILED}
_GLOBAL_AMSL = frozenset({ml.MAV_FRAME_GLOBAL, ml.MAV_FRAME_GLOBAL_INT})
_GLOBAL_RELATIVE = frozenset({ml.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                              ml.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
_POSITION_IGNORE_BITS = 0b111  # type_mask bits: x, y, z ignored
_MODE_NUMBERS = frozenset(int(m) for m in kin.CopterMode)


@dataclass(frozen=True)
class Command:
    """A COMMAND_LONG or COMMAND_INT, normalised: ``params`` are param1..7 (for
    COMMAND_INT param5/6 are the integer x/y and param7 is z); ``frame`` is None for
    COMMAND_LONG."""

    command: int
    params: tuple[float, ...]
    frame: int | None
    src: tuple[int, int]


@dataclass(frozen=True)
class Reply:
    """A COMMAND_ACK to send, and what to send right after it."""

    result: int
    param2: int = 0
    after: Callable[[], None] | None = None


ACCEPTED = Reply(ml.MAV_RESULT_ACCEPTED)


def _as_int(x: float) -> int | None:
    """``x`` as an int if it is a finite integral value, else None."""
    if not math.isfinite(x) or x != int(x):
        return None
    return int(x)


class CommandedVehicle(VehicleView, Protocol):
    """What :class:`CommandHandler` uses of its vehicle: the view, its telemetry and time."""

    telemetry: Telemetry

    def advance_steps(self, n: int, *, deadline: float | None = None) -> int: ...


class CommandHandler:
    """Turns incoming messages into transitions of the vehicle's flight state."""

    def __init__(self, vehicle: CommandedVehicle) -> None:
        self.v = vehicle
        self._last: dict[tuple[int, int], tuple[tuple, Reply]] = {}
        self._messages: dict[str, Callable[[Any, Any], None]] = {
            "HEARTBEAT": lambda conn, msg: None,
            "COMMAND_LONG": self._command_long,
            "COMMAND_INT": self._command_int,
            "SET_MODE": self._set_mode_message,
            "SET_POSITION_TARGET_LOCAL_NED": self._position_target,
            "PARAM_REQUEST_LIST": self._param_request_list,
            "PARAM_REQUEST_READ": self._param_request_read,
            "PARAM_SET": self._param_set,
            **MissionProtocol(vehicle, self._for_me).handlers(),
        }
        self._commands: dict[int, Callable[[Command], Reply]] = {
            ml.MAV_CMD_COMPONENT_ARM_DISARM: self._arm_disarm,
            ml.MAV_CMD_DO_SET_MODE: self._do_set_mode,
            ml.MAV_CMD_NAV_TAKEOFF: self._takeoff,
            ml.MAV_CMD_NAV_LAND: lambda c: self._enter(kin.CopterMode.LAND),
            ml.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda c: self._enter(kin.CopterMode.RTL),
            ml.MAV_CMD_GET_HOME_POSITION: lambda c: Reply(
                ml.MAV_RESULT_ACCEPTED, after=lambda: self.v.telemetry.send(HOME_POSITION)),
            ml.MAV_CMD_REQUEST_MESSAGE: self._request_message,
            ml.MAV_CMD_SET_MESSAGE_INTERVAL: self._set_message_interval,
            ml.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._autopilot_capabilities,
            ml.MAV_CMD_DO_REPOSITION: self._reposition,
            MAV_CMD_TDE_STEP: self._step,
        }

    # -- message level --------------------------------------------------------------------
    def dispatch(self, conn: Any, msg: Any) -> None:
        handler = self._messages.get(msg.get_type())
        if handler is None:
            self.v.stats.ignored += 1
            return
        handler(conn, msg)

    def _for_me(self, target_system: int, target_component: int | None = None) -> bool:
        """Addressed here: ``target_system`` 0 or ours, ``target_component`` 0 or ours."""
        cfg = self.v.config
        ok = target_system in (0, cfg.sysid) and target_component in (None, 0, cfg.compid)
        if not ok:
            self.v.stats.not_for_me += 1
        return ok

    def _command_long(self, conn: Any, msg: Any) -> None:
        if not self._for_me(msg.target_system, msg.target_component):
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                  msg.param7)
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        cmd = Command(msg.command, params, None, src)
        key = (msg.command, params)
        last = self._last.get(src)
        if msg.confirmation > 0 and last is not None and last[0] == key:
            self.v.stats.duplicates += 1
            self._ack(conn, cmd, last[1])  # the same answer (and message), not a second run
            return
        reply = self._execute(cmd)
        self._last[src] = (key, reply)
        self._ack(conn, cmd, reply)

    def _command_int(self, conn: Any, msg: Any) -> None:
        if not self._for_me(msg.target_system, msg.target_component):
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y),
                  msg.z)
        cmd = Command(msg.command, params, msg.frame, (msg.get_srcSystem(), msg.get_srcComponent()))
        self._ack(conn, cmd, self._execute(cmd))

    def _execute(self, cmd: Command) -> Reply:
        handler = self._commands.get(cmd.command)
        if handler is None:
            return Reply(ml.MAV_RESULT_UNSUPPORTED)
        return handler(cmd)

    def _ack(self, conn: Any, cmd: Command, reply: Reply) -> None:
        p2 = max(-(2**31), min(2**31 - 1, reply.param2))
        with only_to(conn, self.v.sender):  # to the peer that asked, not every client
            conn.mav.command_ack_send(cmd.command, reply.result, 0, p2, cmd.src[0], cmd.src[1])
        self.v.stats.acks[ml.enums["MAV_RESULT"][reply.result].name] += 1
        if reply.after is not None:
            reply.after()

    def _apply(self, transition: kin.Transition) -> Reply:
        state, refusal = transition
        self.v.state = state
        if refusal is None:
            return ACCEPTED
        self.v.statustext(ml.MAV_SEVERITY_WARNING, refusal.reason)
        return Reply(_RESULT_OF[refusal.kind])

    def _enter(self, mode: kin.CopterMode) -> Reply:
        return self._apply(kin.set_mode(self.v.state, mode))

    def _deny(self, reason: str) -> Reply:
        return self._apply((self.v.state, kin.Refusal(kin.RefusalKind.DENIED, reason)))

    # -- commands ----------------------------------------------------------------------------
    def _arm_disarm(self, c: Command) -> Reply:
        p1, p2 = c.params[0], c.params[1]
        if p1 == 1.0:
            return self._apply(kin.arm(self.v.state))
        if p1 == 0.0:
            return self._apply(kin.disarm(self.v.state, force=p2 == FORCE_DISARM_MAGIC))
        return self._deny(f"ARM_DISARM param1 must be 0 or 1, got {p1:g}")

    def _mode_of(self, base_mode: float, custom_mode: float) -> kin.CopterMode | str:
        base, custom = _as_int(base_mode), _as_int(custom_mode)
        if base is None or not base & ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return f"base mode {base_mode:g} lacks the CUSTOM_MODE flag"
        if custom is None or custom not in _MODE_NUMBERS:
            return f"unknown custom mode {custom_mode:g}"
        return kin.CopterMode(custom)

    def _do_set_mode(self, c: Command) -> Reply:
        mode = self._mode_of(c.params[0], c.params[1])
        if isinstance(mode, str):
            return self._deny(mode)
        return self._apply(kin.set_mode(self.v.state, mode))

    def _altitude_ok(self, alt_m: float) -> bool:
        return math.isfinite(alt_m) and 0.0 < alt_m <= self.v.config.max_alt_m

    def _takeoff(self, c: Command) -> Reply:
        alt = c.params[6]
        if not self._altitude_ok(alt):
            top = self.v.config.max_alt_m
            return self._deny(f"takeoff altitude {alt:g} m outside (0, {top:g}]")
        return self._apply(kin.takeoff(self.v.state, alt))

    def _request_message(self, c: Command) -> Reply:
        msgid = _as_int(c.params[0])
        if msgid is None or msgid not in self.v.telemetry.requestable:
            return self._deny(f"cannot send message id {c.params[0]:g}")
        return Reply(ml.MAV_RESULT_ACCEPTED, after=lambda: self.v.telemetry.send(msgid))

    def _set_message_interval(self, c: Command) -> Reply:
        msgid = _as_int(c.params[0])
        if msgid is None or not self.v.telemetry.set_interval(msgid, c.params[1]):
            return self._deny(f"cannot stream message {c.params[0]:g} at {c.params[1]:g} us")
        return ACCEPTED

    def _autopilot_capabilities(self, c: Command) -> Reply:
        return Reply(ml.MAV_RESULT_ACCEPTED,
                     after=lambda: self.v.telemetry.send(AUTOPILOT_VERSION))

    def _reposition_target(self, c: Command) -> tuple[float, float, float] | str:
        """DO_REPOSITION's target as NED metres, or the reason it is invalid."""
        geo, p = self.v.config.geo, c.params
        if c.frame is None:  # COMMAND_LONG: degrees, altitude above home
            lat, lon, alt = p[4], p[5], p[6]
        elif c.frame in _GLOBAL_AMSL | _GLOBAL_RELATIVE:
            lat, lon, alt = p[4] * 1e-7, p[5] * 1e-7, p[6]
            if c.frame in _GLOBAL_AMSL:
                alt -= geo.home_alt_amsl_m
        else:
            return f"DO_REPOSITION frame {c.frame} not supported"
        if math.isnan(alt):
            alt = self.v.state.altitude_m
        if not (math.isfinite(lat) and math.isfinite(lon)):
            return "DO_REPOSITION lat/lon not finite"
        n, e = geo.latlon_to_ned(lat, lon)
        if not geo.contains_ned(n, e):
            return f"target cell {geo.ned_to_cell(n, e)} outside the geofence"
        if not self._altitude_ok(alt):
            return f"target altitude {alt:.1f} m outside (0, {self.v.config.max_alt_m:g}]"
        return n, e, -alt

    def _reposition(self, c: Command) -> Reply:
        target = self._reposition_target(c)
        if isinstance(target, str):
            return self._deny(target)
        flags = _as_int(c.params[1]) or 0
        state = self.v.state
        change_mode = bool(flags & ml.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE)
        if change_mode and state.mode is not kin.CopterMode.GUIDED:
            if not (state.armed and state.airborne):
                return self._apply(kin.goto(state, target))  # refused: not flying
            state, _ = kin.set_mode(state, kin.CopterMode.GUIDED)
        return self._apply(kin.goto(state, target))

    def _step(self, c: Command) -> Reply:
        if not self.v.config.lockstep:
            return self._deny("TDE_STEP needs lockstep mode")
        seconds = c.params[0]
        if not (math.isfinite(seconds) and 0.0 <= seconds <= MAX_STEP_S):
            return self._deny(f"TDE_STEP seconds {seconds:g} outside [0, {MAX_STEP_S:g}]")
        dt = self.v.config.physics_dt_s
        n = round(seconds / dt)
        end_ms = round((self.v.steps + n) * dt * 1000.0)
        if end_ms > MAX_LOCKSTEP_MS:
            return self._deny(f"TDE_STEP to {end_ms} ms is past the {MAX_LOCKSTEP_MS} ms "
                              f"(24.8 days) an ack can carry; restart the vehicle")
        if self.v.advance_steps(n) < n:  # the vehicle is being stopped
            return self._apply((self.v.state, kin.Refusal(
                kin.RefusalKind.FAILED, "TDE_STEP interrupted: the vehicle is stopping")))
        return Reply(ml.MAV_RESULT_ACCEPTED, self.v.time_boot_ms)

    # -- other messages ----------------------------------------------------------------------
    def _set_mode_message(self, conn: Any, msg: Any) -> None:
        if not self._for_me(msg.target_system):
            return
        mode = self._mode_of(msg.base_mode, msg.custom_mode)
        reply = self._deny(mode) if isinstance(mode, str) else self._apply(
            kin.set_mode(self.v.state, mode))
        # ArduPilot acknowledges SET_MODE with a COMMAND_ACK whose command is the message id
        self._ack(conn, Command(ml.MAVLINK_MSG_ID_SET_MODE, (), None,
                                (msg.get_srcSystem(), msg.get_srcComponent())), reply)

    def _position_target(self, conn: Any, msg: Any) -> None:
        """SET_POSITION_TARGET_LOCAL_NED, which has no acknowledgement of its own: a refused
        target is counted (``stats.refused_targets``) and reported in a STATUSTEXT;
        MAV_CMD_DO_REPOSITION is the acknowledged way to send a target."""
        if not self._for_me(msg.target_system, msg.target_component):
            return
        reason = self._local_target_problem(msg)
        transition = (self.v.state, kin.Refusal(kin.RefusalKind.DENIED, reason)) if reason \
            else kin.goto(self.v.state, (msg.x, msg.y, msg.z))
        if transition[1] is None:
            self.v.stats.accepted_targets += 1
            self.v.state = transition[0]
            return
        self.v.stats.refused_targets += 1
        self.v.statustext(ml.MAV_SEVERITY_WARNING, "Target refused: " + transition[1].reason)

    def _local_target_problem(self, msg: Any) -> str | None:
        if msg.coordinate_frame != ml.MAV_FRAME_LOCAL_NED:
            return f"frame {msg.coordinate_frame} (only LOCAL_NED)"
        if msg.type_mask & _POSITION_IGNORE_BITS:
            return "only position targets"
        if not all(math.isfinite(x) for x in (msg.x, msg.y, msg.z)):
            return "position not finite"
        if not self.v.config.geo.contains_ned(msg.x, msg.y):
            return "outside the geofence"
        if not self._altitude_ok(-msg.z):
            return f"altitude {-msg.z:.1f} m out of range"
        return None

    def _param_request_list(self, conn: Any, msg: Any) -> None:
        if self._for_me(msg.target_system, msg.target_component):
            for i in range(len(self._param_names())):
                self.v.telemetry.send_param(conn.mav, i)

    def _param_names(self) -> list[str]:
        return [name for name, _ in vehicle_params(self.v)]

    def _param_index(self, msg: Any, index: int) -> int | None:
        names = self._param_names()
        if 0 <= index < len(names):
            return index
        name = msg.param_id if isinstance(msg.param_id, str) else ""
        return names.index(name) if name in names else None

    def _param_request_read(self, conn: Any, msg: Any) -> None:
        if not self._for_me(msg.target_system, msg.target_component):
            return
        i = self._param_index(msg, msg.param_index)
        if i is not None:
            self.v.telemetry.send_param(conn.mav, i)

    def _param_set(self, conn: Any, msg: Any) -> None:
        """Parameters are read-only: answer with the unchanged value, as the protocol asks."""
        if not self._for_me(msg.target_system, msg.target_component):
            return
        i = self._param_index(msg, -1)
        if i is not None:
            self.v.statustext(ml.MAV_SEVERITY_WARNING, "Parameters are read-only")
            self.v.telemetry.send_param(conn.mav, i)

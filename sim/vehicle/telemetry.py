"""What the simulated vehicle sends: periodic telemetry, requested messages, parameters.

Periodic messages go out on physics steps ``k`` that are multiples of their interval
(in steps), in the fixed order of :data:`STREAM_ORDER`, so the telemetry sequence is a
function of the step counter and the vehicle state only. Default rates: HEARTBEAT and
EXTENDED_SYS_STATE at ``heartbeat_hz``; SYS_STATUS, GLOBAL_POSITION_INT and
LOCAL_POSITION_NED at ``telemetry_hz`` (simulated time). SET_MESSAGE_INTERVAL changes
them per message.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from common.mavlink import ml
from common.mavlink.protocol import CopterMode
from sim.vehicle.vehicle_view import VehicleView

HEARTBEAT = ml.MAVLINK_MSG_ID_HEARTBEAT
SYS_STATUS = ml.MAVLINK_MSG_ID_SYS_STATUS
GLOBAL_POSITION_INT = ml.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
LOCAL_POSITION_NED = ml.MAVLINK_MSG_ID_LOCAL_POSITION_NED
EXTENDED_SYS_STATE = ml.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
HOME_POSITION = ml.MAVLINK_MSG_ID_HOME_POSITION
AUTOPILOT_VERSION = ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION

#: Streamed messages, in the order they are sent within one step.
STREAM_ORDER = (HEARTBEAT, SYS_STATUS, GLOBAL_POSITION_INT, LOCAL_POSITION_NED, EXTENDED_SYS_STATE)
#: SYS_STATUS sensors, present, enabled and healthy: the IMU, GPS and the geofence (the
#: vehicle enforces it, refusing targets off the map, so it is never breached; without
#: the bit a ground station reports "fence breach").
_SENSORS = (ml.MAV_SYS_STATUS_SENSOR_3D_GYRO | ml.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | ml.MAV_SYS_STATUS_SENSOR_3D_MAG | ml.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | ml.MAV_SYS_STATUS_SENSOR_GPS | ml.MAV_SYS_STATUS_GEOFENCE)
_CAPABILITIES = (ml.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | ml.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                 | ml.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                 | ml.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED)
_UINT16_MAX = 65535
_NAMES = {m: ml.mavlink_map[m].msgname for m in (*STREAM_ORDER, HOME_POSITION, AUTOPILOT_VERSION)}


#: STATUSTEXT's text field, characters; the most chunks one text may take (uint8 chunk_seq).
STATUSTEXT_LEN = 50
MAX_STATUSTEXT_CHUNKS = 256


def statustext_chunks(text: str) -> list[bytes]:
    """``text`` as the texts of MAVLink 2 chunked STATUSTEXTs (the ``id``/``chunk_seq``
    extension): one chunk when it fits in :data:`STATUSTEXT_LEN` characters, else chunks
    of which every one but the last is exactly 50 characters (a receiver takes a shorter
    one, i.e. one with a NUL, as the last; after a last chunk of exactly 50 an empty one
    ends the text). Splits at a word boundary where one lies in the second half of the
    50 characters, padding that chunk with spaces to full length; else it cuts mid-word."""
    data = text.encode("ascii", "replace")
    if len(data) <= STATUSTEXT_LEN:
        return [data]
    chunks = []
    while len(data) > STATUSTEXT_LEN and len(chunks) < MAX_STATUSTEXT_CHUNKS - 2:
        cut = data.rfind(b" ", 0, STATUSTEXT_LEN) + 1  # the space ends this chunk
        if cut <= STATUSTEXT_LEN // 2:
            cut = STATUSTEXT_LEN
        chunks.append(data[:cut].ljust(STATUSTEXT_LEN))
        data = data[cut:]
    chunks.append(data[:STATUSTEXT_LEN])  # (what is left past 254 chunks is dropped)
    if len(chunks[-1]) == STATUSTEXT_LEN:
        chunks.append(b"")
    return chunks


def _int16(x: float) -> int:
    return max(-32768, min(32767, round(x)))


def _deg_e7(deg: float) -> int:
    return round(deg * 1e7)


def vehicle_params(vehicle: VehicleView) -> list[tuple[str, float]]:
    """The (read-only) parameters PARAM_REQUEST_LIST reports, ArduPilot names where they
    exist (speeds in cm/s as ArduPilot has them), ``TDE_*`` for the simulator's own."""
    c = vehicle.config
    lim, geo = c.limits, c.geo
    return [
        ("SYSID_THISMAV", float(c.sysid)),
        ("WPNAV_SPEED", lim.max_speed_mps * 100.0),
        ("WPNAV_SPEED_UP", lim.max_climb_mps * 100.0),
        ("WPNAV_SPEED_DN", lim.max_descent_mps * 100.0),
        ("WPNAV_ACCEL", lim.max_accel_mps2 * 100.0),
        ("FENCE_ALT_MAX", float(c.max_alt_m)),
        ("FS_GCS_TIMEOUT", float(c.failsafe_timeout_s or 0.0)),
        ("TDE_CELL_SIZE", float(geo.cell_size_m)),
        ("TDE_MAP_ROWS", float(geo.map_shape[0])),
        ("TDE_MAP_COLS", float(geo.map_shape[1])),
        ("TDE_HOME_ROW", float(geo.home_cell[0])),
        ("TDE_HOME_COL", float(geo.home_cell[1])),
        ("TDE_PHYS_DT", float(c.physics_dt_s)),
        ("TDE_SPEEDUP", float(vehicle.clock.factor)),
        ("TDE_LOCKSTEP", 1.0 if c.lockstep else 0.0),
    ]


class Telemetry:
    """Message builders and the per-message stream schedule of one vehicle."""

    def __init__(self, vehicle: VehicleView) -> None:
        self.vehicle = vehicle
        cfg = vehicle.config
        slow, fast = cfg.interval_steps(cfg.heartbeat_hz), cfg.interval_steps(cfg.telemetry_hz)
        self.default_interval: dict[int, int] = {
            HEARTBEAT: slow, SYS_STATUS: fast, GLOBAL_POSITION_INT: fast,
            LOCAL_POSITION_NED: fast, EXTENDED_SYS_STATE: slow,
        }
        #: Interval in physics steps per streamed message; 0 = not streamed.
        self.interval = {m: self.default_interval[m] for m in STREAM_ORDER}
        self._builders: dict[int, Callable[[Any], None]] = {
            HEARTBEAT: self._heartbeat, SYS_STATUS: self._sys_status,
            GLOBAL_POSITION_INT: self._global_position, LOCAL_POSITION_NED: self._local_position,
            EXTENDED_SYS_STATE: self._extended_sys_state, HOME_POSITION: self._home_position,
            AUTOPILOT_VERSION: self._autopilot_version,
        }

    @property
    def requestable(self) -> frozenset[int]:
        """Message ids REQUEST_MESSAGE can ask for."""
        return frozenset(self._builders)

    def send_due(self, step: int) -> None:
        """Send every streamed message whose interval divides ``step``."""
        for msgid in STREAM_ORDER:
            n = self.interval[msgid]
            if n and step % n == 0:
                self.vehicle.broadcast(self._builders[msgid], _NAMES[msgid])

    def send(self, msgid: int) -> bool:
        """Send one message now (REQUEST_MESSAGE); False when the id is not supported."""
        builder = self._builders.get(msgid)
        if builder is None:
            return False
        self.vehicle.broadcast(builder, _NAMES[msgid])
        return True

    def set_interval(self, msgid: int, interval_us: float) -> bool:
        """SET_MESSAGE_INTERVAL: -1 stops, 0 restores the default, > 0 sets it (rounded to
        whole physics steps, at least one). False when refused (unknown id, bad value)."""
        if msgid not in self.interval or interval_us != interval_us:  # NaN
            return False
        if interval_us == -1:
            self.interval[msgid] = 0
        elif interval_us == 0:
            self.interval[msgid] = self.default_interval[msgid]
        elif 0 < interval_us <= 3.6e9:
            dt = self.vehicle.config.physics_dt_s
            self.interval[msgid] = max(1, round(interval_us * 1e-6 / dt))
        else:
            return False
        return True

    # -- builders ------------------------------------------------------------------------
    def _heartbeat(self, mav: Any) -> None:
        s = self.vehicle.state
        base = ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | ml.MAV_MODE_FLAG_STABILIZE_ENABLED
        if s.mode is CopterMode.GUIDED:
            base |= ml.MAV_MODE_FLAG_GUIDED_ENABLED
        if s.armed:
            base |= ml.MAV_MODE_FLAG_SAFETY_ARMED
        if s.failsafe:
            status = ml.MAV_STATE_CRITICAL
        else:
            status = ml.MAV_STATE_ACTIVE if s.armed else ml.MAV_STATE_STANDBY
        mav.heartbeat_send(ml.MAV_TYPE_QUADROTOR, ml.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                           int(s.mode), status)

    def _sys_status(self, mav: Any) -> None:
        st = self.vehicle.stats
        errors = min(_UINT16_MAX, st.malformed + st.bad_signature)
        mav.sys_status_send(_SENSORS, _SENSORS, _SENSORS, 0, 12600, -1, 100, 0, errors,
                            0, 0, 0, 0)

    def _global_position(self, mav: Any) -> None:
        v = self.vehicle
        (n, e, d), (vn, ve, vd) = v.state.body.position, v.state.body.velocity
        lat, lon = v.config.geo.ned_to_latlon(n, e)
        alt_amsl = v.config.geo.home_alt_amsl_m - d
        mav.global_position_int_send(
            v.time_boot_ms, _deg_e7(lat), _deg_e7(lon), round(alt_amsl * 1000.0),
            round(-d * 1000.0), _int16(vn * 100.0), _int16(ve * 100.0), _int16(vd * 100.0),
            _UINT16_MAX,
        )

    def _local_position(self, mav: Any) -> None:
        v = self.vehicle
        (n, e, d), (vn, ve, vd) = v.state.body.position, v.state.body.velocity
        mav.local_position_ned_send(v.time_boot_ms, n, e, d, vn, ve, vd)

    def _extended_sys_state(self, mav: Any) -> None:
        s = self.vehicle.state
        if not s.airborne:
            landed = ml.MAV_LANDED_STATE_ON_GROUND
        elif s.mode is CopterMode.LAND:
            landed = ml.MAV_LANDED_STATE_LANDING
        else:
            landed = ml.MAV_LANDED_STATE_IN_AIR
        mav.extended_sys_state_send(ml.MAV_VTOL_STATE_UNDEFINED, landed)

    def _home_position(self, mav: Any) -> None:
        v = self.vehicle
        geo = v.config.geo
        mav.home_position_send(
            _deg_e7(geo.home_lat_deg), _deg_e7(geo.home_lon_deg),
            round(geo.home_alt_amsl_m * 1000.0), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
            0.0, 0.0, 0.0, round(v.sim_time_s * 1e6),  # uint64 us: never wraps
        )

    def _autopilot_version(self, mav: Any) -> None:
        sysid = self.vehicle.config.sysid
        mav.autopilot_version_send(_CAPABILITIES, 0x04050000, 0, 0, 0, [0] * 8, [0] * 8,
                                   [0] * 8, 0, 0, sysid)

    def send_param(self, mav: Any, index: int) -> None:
        """One PARAM_VALUE (REAL32) for parameter ``index`` of :func:`vehicle_params`."""
        params = vehicle_params(self.vehicle)
        name, value = params[index]
        self.vehicle.send_guarded(mav, lambda m: m.param_value_send(
            name.encode("ascii"), value, ml.MAV_PARAM_TYPE_REAL32, len(params), index),
            "PARAM_VALUE")

"""Simple multicopter kinematics and flight modes, in metres and seconds (pure).

A point mass in local NED (:mod:`common.mavlink.geo`) that brakes exactly onto its target
(:func:`step_towards`), and ArduPilot Copter's flight modes (``CopterMode``, from
:mod:`common.mavlink.protocol`) as pure transition functions over the frozen
:class:`CopterState`; a refused transition returns a :class:`Refusal` that the MAVLink shim
turns into a COMMAND_ACK result. The model and the modes' rules: ``docs/vehicle.md``,
"Kinematics and flight modes". No transport, no clock, no randomness here.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, replace

from common.errors import TdeError
from common.mavlink.protocol import CopterMode

Vec3 = tuple[float, float, float]
ZERO: Vec3 = (0.0, 0.0, 0.0)


#: Modes from which the motors may be armed (ArduPilot refuses to arm in LAND / RTL).
ARMABLE_MODES = frozenset({CopterMode.STABILIZE, CopterMode.GUIDED, CopterMode.LOITER})


class KinematicsError(TdeError, ValueError):
    """Invalid kinematic limits; the message names the field."""


#: Largest speed limit, m/s: MAVLink reports velocities in int16 cm/s (at most 327.67 m/s).
MAX_SPEED_MPS = 300.0
#: Largest acceleration limit, m/s^2 (about 10 g, beyond any multicopter).
MAX_ACCEL_MPS2 = 100.0


@dataclass(frozen=True, kw_only=True)
class KinematicLimits:
    """Speed limits (m/s, each in (0, :data:`MAX_SPEED_MPS`]), acceleration limit (m/s^2,
    in (0, :data:`MAX_ACCEL_MPS2`]) and arrival tolerance (m)."""

    max_speed_mps: float = 5.0
    max_climb_mps: float = 2.5
    max_descent_mps: float = 1.5
    max_accel_mps2: float = 2.5
    arrive_tol_m: float = 0.01

    def __post_init__(self) -> None:
        for name, unit, top in (("max_speed_mps", "m/s", MAX_SPEED_MPS),
                                ("max_climb_mps", "m/s", MAX_SPEED_MPS),
                                ("max_descent_mps", "m/s", MAX_SPEED_MPS),
                                ("max_accel_mps2", "m/s^2", MAX_ACCEL_MPS2),
                                ("arrive_tol_m", "m", math.inf)):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and 0 < value <= top):
                limit = f" (at most {top:g})" if math.isfinite(top) else ""
                raise KinematicsError(
                    f"{name} must be a positive number of {unit}{limit}, got {value!r}")


@dataclass(frozen=True)
class KinematicState:
    """Position (NED, m) and velocity (NED, m/s) of the point mass."""

    position: Vec3 = ZERO
    velocity: Vec3 = ZERO


def _norm(v: Vec3) -> float:
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


def _sub(a: Vec3, b: Vec3) -> Vec3:
    return a[0] - b[0], a[1] - b[1], a[2] - b[2]


def stopping_speed(distance_m: float, max_speed: float, max_accel: float, dt: float) -> float:
    """Largest speed (m/s) from which the integrator of :func:`step_towards` still stops
    within ``distance_m``: ``min(v_max, sqrt((a dt/2)^2 + 2 a d) - a dt/2, d / dt)``.

    Braking by ``a dt`` per step from ``v = m a dt`` covers ``a dt^2 m (m + 1) / 2``
    metres (this step included); solving for ``v`` gives the middle term, whose
    continuous limit is ``sqrt(2 a d)``. The last term keeps one step from overshooting."""
    if distance_m <= 0.0:
        return 0.0
    half = 0.5 * max_accel * dt
    braking = math.sqrt(half * half + 2.0 * max_accel * distance_m) - half
    return min(max_speed, braking, distance_m / dt)


def desired_velocity(position: Vec3, target: Vec3, limits: KinematicLimits, dt: float) -> Vec3:
    """Velocity (m/s, NED) the braking profile asks for at ``position`` towards ``target``."""
    dn, de, dd = _sub(target, position)
    dist_h = math.hypot(dn, de)
    a = limits.max_accel_mps2
    s = stopping_speed(dist_h, limits.max_speed_mps, a, dt)
    vn, ve = (dn / dist_h * s, de / dist_h * s) if dist_h > 0.0 else (0.0, 0.0)
    v_vert_max = limits.max_descent_mps if dd > 0.0 else limits.max_climb_mps
    vd = math.copysign(stopping_speed(abs(dd), v_vert_max, a, dt), dd)
    return vn, ve, vd


def _limited_change(want: Vec3, have: Vec3, cap: float) -> Vec3:
    """``want - have`` with its horizontal and its vertical part each capped at ``cap``."""
    dn, de, dd = _sub(want, have)
    h = math.hypot(dn, de)
    if h > cap:
        dn, de = dn * cap / h, de * cap / h
    return dn, de, max(-cap, min(cap, dd))


def step_towards(
    state: KinematicState, target: Vec3, limits: KinematicLimits, dt: float
) -> KinematicState:
    """One physics step of ``dt`` seconds towards ``target``.

    For the horizontal and the vertical distance to the target separately, the largest
    speed from which the vehicle can still stop exactly on it (:func:`stopping_speed`,
    with separate horizontal, climb and descent limits, so a head-on approach never
    overshoots); the velocity changes towards that by at most ``a dt``, horizontally and
    vertically separately, and the position integrates semi-implicitly (``p += v_new dt``).
    Within ``arrive_tol_m`` of the target and slow enough to stop in one step, the vehicle
    snaps onto it with zero velocity, so each target is reached after a deterministic,
    finite number of steps.
    """
    want = desired_velocity(state.position, target, limits, dt)
    cap = limits.max_accel_mps2 * dt
    dv = _limited_change(want, state.velocity, cap)
    v = state.velocity
    v_new = (v[0] + dv[0], v[1] + dv[1], v[2] + dv[2])
    p = state.position
    p_new = (p[0] + v_new[0] * dt, p[1] + v_new[1] * dt, p[2] + v_new[2] * dt)
    if _norm(_sub(p_new, target)) <= limits.arrive_tol_m and _norm(v_new) <= cap:
        return KinematicState(position=target, velocity=ZERO)
    return KinematicState(position=p_new, velocity=v_new)


def steps_to_reach(
    state: KinematicState, target: Vec3, limits: KinematicLimits, dt: float, max_steps: int
) -> int | None:
    """Number of steps until the vehicle rests exactly on ``target`` (None: not within
    ``max_steps``). Deterministic: the same inputs always give the same count."""
    for k in range(max_steps + 1):
        if state.position == target and state.velocity == ZERO:
            return k
        state = step_towards(state, target, limits, dt)
    return None


# -- flight logic ----------------------------------------------------------------


class RefusalKind(enum.Enum):
    """Why a transition was refused: DENIED = bad parameter, FAILED = wrong vehicle state."""

    DENIED = "denied"
    FAILED = "failed"


@dataclass(frozen=True)
class Refusal:
    kind: RefusalKind
    reason: str


@dataclass(frozen=True, kw_only=True)
class CopterState:
    """Flight state. ``target`` is where the position controller is heading (NED, m);
    ``airborne`` is False on the ground; ``failsafe`` is True while the controller link is
    considered lost."""

    body: KinematicState = KinematicState()
    mode: CopterMode = CopterMode.STABILIZE
    armed: bool = False
    airborne: bool = False
    target: Vec3 | None = None
    failsafe: bool = False

    @property
    def altitude_m(self) -> float:
        """Height above home ground, metres (``-down``)."""
        return -self.body.position[2]


Transition = tuple[CopterState, Refusal | None]


def _failed(state: CopterState, reason: str) -> Transition:
    return state, Refusal(RefusalKind.FAILED, reason)


def _hold_target(state: CopterState, mode: CopterMode) -> Vec3 | None:
    """Where the vehicle heads after entering ``mode`` (None on the ground)."""
    if not state.airborne:
        return None
    n, e, d = state.body.position
    if mode is CopterMode.LAND:
        return n, e, 0.0
    if mode is CopterMode.RTL:
        return 0.0, 0.0, d
    return n, e, d


def set_mode(state: CopterState, mode: CopterMode) -> Transition:
    """Change flight mode; airborne, the new mode's target starts from the current position."""
    if mode is CopterMode.RTL and not state.airborne:
        return _failed(state, "RTL needs the vehicle in the air")
    return replace(state, mode=mode, target=_hold_target(state, mode)), None


def arm(state: CopterState) -> Transition:
    if state.armed:
        return state, None
    if state.mode not in ARMABLE_MODES:
        return _failed(state, f"cannot arm in mode {state.mode.name}")
    return replace(state, armed=True), None


def disarm(state: CopterState, *, force: bool = False) -> Transition:
    """Disarm; in the air only with ``force`` (the vehicle then drops to the ground)."""
    if state.airborne and not force:
        return _failed(state, "refusing to disarm in the air")
    n, e, _ = state.body.position
    body = KinematicState(position=(n, e, 0.0)) if state.airborne else state.body
    return replace(state, armed=False, airborne=False, target=None, body=body), None


def takeoff(state: CopterState, altitude_m: float) -> Transition:
    """Climb to ``altitude_m`` above home ground (GUIDED, armed, on the ground)."""
    if not (math.isfinite(altitude_m) and altitude_m > 0.0):
        return state, Refusal(RefusalKind.DENIED, f"takeoff altitude {altitude_m:g} m is not > 0")
    if state.mode is not CopterMode.GUIDED:
        return _failed(state, "takeoff needs GUIDED mode")
    if not state.armed:
        return _failed(state, "takeoff needs the vehicle armed")
    if state.airborne:
        return _failed(state, "already flying")
    n, e, _ = state.body.position
    return replace(state, airborne=True, target=(n, e, -float(altitude_m))), None


def goto(state: CopterState, target: Vec3) -> Transition:
    """Fly to ``target`` (NED, m): GUIDED, armed and airborne. Geofencing is the caller's."""
    if not all(math.isfinite(x) for x in target):
        return state, Refusal(RefusalKind.DENIED, "target is not finite")
    if state.mode is not CopterMode.GUIDED:
        return _failed(state, f"targets need GUIDED (mode is {state.mode.name})")
    if not (state.armed and state.airborne):
        return _failed(state, "targets need the vehicle armed and flying")
    return replace(state, target=tuple(float(x) for x in target)), None  # type: ignore[arg-type]


#: Modes a failsafe does not interrupt: a landing (and RTL, which ends in one) carries on,
#: as ArduPilot Copter keeps landing when its GCS failsafe triggers.
FAILSAFE_CONTINUES = frozenset({CopterMode.LAND, CopterMode.RTL})


def enter_failsafe(state: CopterState) -> CopterState:
    """Controller lost: in the air switch to BRAKE and hold the current position, unless
    landing or returning (:data:`FAILSAFE_CONTINUES`), which carries on."""
    if state.failsafe:
        return state
    if state.airborne and state.mode not in FAILSAFE_CONTINUES:
        state, _ = set_mode(state, CopterMode.BRAKE)
    return replace(state, failsafe=True)


def clear_failsafe(state: CopterState) -> CopterState:
    """Controller heard again: the status recovers, the mode stays until commanded."""
    return replace(state, failsafe=False) if state.failsafe else state


def step(state: CopterState, limits: KinematicLimits, dt: float) -> CopterState:
    """Advance the flight by one physics step of ``dt`` seconds.

    On the ground nothing moves. In the air the body moves towards ``target``; on
    reaching the RTL point the mode becomes LAND; touching the ground in LAND lands and
    disarms (as ArduPilot does)."""
    if not state.airborne or state.target is None:
        return state
    body = step_towards(state.body, state.target, limits, dt)
    state = replace(state, body=body)
    if body.position != state.target:
        return state
    if state.mode is CopterMode.RTL:
        return set_mode(state, CopterMode.LAND)[0]
    if state.mode is CopterMode.LAND and body.position[2] >= 0.0:
        return replace(state, airborne=False, armed=False, target=None)
    return state

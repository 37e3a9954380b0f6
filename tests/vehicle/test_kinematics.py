"""Pure parts of the simulated vehicle: kinematics, flight modes, the grid <-> geo mapping."""

from __future__ import annotations

import ast
import itertools
import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.errors import TdeError
from common.mavlink import geo as geo_module
from common.mavlink.geo import EARTH_RADIUS_M, GeoError, GeoFrame
from sim.vehicle import kinematics as kin

DT = 0.02
LIM = kin.KinematicLimits()  # 5 m/s, climb 2.5, descent 1.5, 2.5 m/s^2


def trapezoid_time(d: float, v: float, a: float) -> float:
    """Continuous-time minimum time over distance d from rest to rest (speed v, accel a)."""
    if d >= v * v / a:
        return d / v + v / a
    return 2.0 * math.sqrt(d / a)


def fly(state: kin.KinematicState, target: kin.Vec3, lim: kin.KinematicLimits = LIM,
        max_steps: int = 20_000) -> list[kin.KinematicState]:
    states = [state]
    for _ in range(max_steps):
        if state.position == target and state.velocity == kin.ZERO:
            return states
        state = kin.step_towards(state, target, lim, DT)
        states.append(state)
    raise AssertionError(f"did not reach {target} in {max_steps} steps")


# -- the braking profile ------------------------------------------------------------------


def test_stopping_speed_hand_worked() -> None:
    # a = 2, dt = 0.1, d = 1: sqrt(0.1^2 + 2*2*1) - 0.1 = 1.902498...
    assert kin.stopping_speed(1.0, 5.0, 2.0, 0.1) == pytest.approx(math.sqrt(4.01) - 0.1)
    # integral m: d = a dt^2 m (m + 1) / 2 with m = 10 -> v = m a dt = 0.5 exactly
    assert kin.stopping_speed(2.5 * 0.02**2 * 55, 5.0, 2.5, 0.02) == pytest.approx(0.5)
    assert kin.stopping_speed(1000.0, 5.0, 2.5, 0.02) == 5.0  # speed limit
    assert kin.stopping_speed(0.001, 5.0, 2.5, 0.5) == pytest.approx(0.002)  # d / dt
    assert kin.stopping_speed(0.0, 5.0, 2.5, 0.02) == 0.0


@settings(derandomize=True, deadline=None, max_examples=200)
@given(d=st.floats(1e-4, 500.0), a=st.floats(0.2, 10.0), dt=st.sampled_from([0.005, 0.02, 0.1]))
def test_stopping_speed_stops_within_distance_slow_formulation(d: float, a: float, dt: float):
    """Independent check: brake by a*dt per step from the profile speed, summing the
    distance step by step. It stops within d up to the residue a dt^2 f (1 - f) / 2 <=
    a dt^2 / 8 of a fractional last step (which the d/dt term of the profile removes in
    flight), and a speed 2 a dt higher would not stop in time."""

    def braking_distance(v: float) -> float:
        travelled = 0.0
        while v > 0:
            travelled += v * dt
            v = max(0.0, v - a * dt)
        return travelled

    v = kin.stopping_speed(d, 1e9, a, dt)
    assert braking_distance(v) <= d + a * dt * dt / 8 + 1e-9 * d
    assert braking_distance(v + 2 * a * dt) > d


# -- moves --------------------------------------------------------------------------------


@pytest.mark.parametrize(("target", "v", "expected_s"), [
    ((100.0, 0.0, -10.0), 5.0, 22.0),            # trapezoid: 100/5 + 5/2.5
    ((0.0, 5.0, -10.0), 5.0, 2 * math.sqrt(2.0)),  # triangle: 2 sqrt(5/2.5)
    ((0.0, 0.0, -30.0), 2.5, 20 / 2.5 + 2.5 / 2.5),  # climb 20 m
    ((0.0, 0.0, -1.0), 1.5, 9 / 1.5 + 1.5 / 2.5),    # descend 9 m
])
def test_move_time_matches_the_continuous_minimum_time(target, v, expected_s) -> None:
    start = kin.KinematicState(position=(0.0, 0.0, -10.0))
    steps = kin.steps_to_reach(start, target, LIM, DT, 10_000)
    assert steps is not None
    assert steps * DT == pytest.approx(expected_s, abs=3 * DT)


def test_steps_to_reach_is_deterministic_and_none_when_too_far() -> None:
    start = kin.KinematicState(position=(1.0, 2.0, -10.0))
    counts = {kin.steps_to_reach(start, (-40.0, 33.0, -12.0), LIM, DT, 10_000) for _ in range(3)}
    assert len(counts) == 1 and None not in counts
    assert kin.steps_to_reach(start, (1e4, 0.0, -10.0), LIM, DT, 100) is None


coords = st.floats(-150.0, 150.0)


@settings(derandomize=True, deadline=None, max_examples=60)
@given(start=st.tuples(coords, coords, st.floats(-60.0, 0.0)),
       target=st.tuples(coords, coords, st.floats(-60.0, 0.0)),
       vmax=st.floats(0.5, 12.0), accel=st.floats(0.5, 6.0))
def test_limits_hold_and_head_on_moves_never_overshoot(start, target, vmax, accel) -> None:
    lim = kin.KinematicLimits(max_speed_mps=vmax, max_climb_mps=vmax / 2,
                              max_descent_mps=vmax / 3, max_accel_mps2=accel)
    states = fly(kin.KinematicState(position=start), target, lim)
    assert states[-1].position == target
    cap = accel * DT * (1 + 1e-9)
    for prev, cur in itertools.pairwise(states):
        vn, ve, vd = cur.velocity
        assert math.hypot(vn, ve) <= vmax * (1 + 1e-9)
        assert -lim.max_climb_mps * (1 + 1e-9) <= vd <= lim.max_descent_mps * (1 + 1e-9)
        dvn, dve, dvd = (c - p for c, p in zip(cur.velocity, prev.velocity, strict=True))
        if cur.velocity != kin.ZERO:  # the final snap may drop a tiny residual speed
            assert math.hypot(dvn, dve) <= cap and abs(dvd) <= cap
        # from rest, head-on: the distance to the target on each axis never grows
        dh_prev = math.dist(prev.position[:2], target[:2])
        assert math.dist(cur.position[:2], target[:2]) <= dh_prev + 1e-9
        assert abs(cur.position[2] - target[2]) <= abs(prev.position[2] - target[2]) + 1e-9
    t_h = trapezoid_time(math.dist(start[:2], target[:2]), vmax, accel)
    v_z = lim.max_descent_mps if target[2] > start[2] else lim.max_climb_mps
    t_v = trapezoid_time(abs(target[2] - start[2]), v_z, accel)
    assert (len(states) - 1) * DT <= max(t_h, t_v) + 5 * DT


def test_limits_validation_is_a_typed_error() -> None:
    with pytest.raises(kin.KinematicsError, match="max_speed_mps"):
        kin.KinematicLimits(max_speed_mps=0.0)
    with pytest.raises(TdeError, match="max_accel_mps2"):
        kin.KinematicLimits(max_accel_mps2=float("nan"))


# -- flight logic -------------------------------------------------------------------------


def ok(transition: kin.Transition) -> kin.CopterState:
    state, refusal = transition
    assert refusal is None, refusal
    return state


def flying(alt: float = 10.0) -> kin.CopterState:
    s = ok(kin.set_mode(kin.CopterState(), kin.CopterMode.GUIDED))
    s = ok(kin.takeoff(ok(kin.arm(s)), alt))
    for _ in range(5000):
        s = kin.step(s, LIM, DT)
        if s.body.position == (0.0, 0.0, -alt):
            return s
    raise AssertionError("takeoff did not finish")


def test_takeoff_needs_guided_and_armed_and_a_positive_altitude() -> None:
    s = kin.CopterState()
    assert kin.takeoff(s, 10)[1].kind is kin.RefusalKind.FAILED  # STABILIZE
    s = ok(kin.set_mode(s, kin.CopterMode.GUIDED))
    assert kin.takeoff(s, 10)[1].kind is kin.RefusalKind.FAILED  # not armed
    s = ok(kin.arm(s))
    for bad in (0.0, -3.0, math.nan, math.inf):
        assert kin.takeoff(s, bad)[1].kind is kin.RefusalKind.DENIED
    s = ok(kin.takeoff(s, 10))
    assert s.airborne and s.target == (0.0, 0.0, -10.0)
    assert kin.takeoff(s, 12)[1].kind is kin.RefusalKind.FAILED  # already flying


def test_arming_rules() -> None:
    s = ok(kin.set_mode(kin.CopterState(), kin.CopterMode.LAND))
    assert kin.arm(s)[1].kind is kin.RefusalKind.FAILED
    assert kin.set_mode(kin.CopterState(), kin.CopterMode.RTL)[1].kind is kin.RefusalKind.FAILED
    s = flying()
    assert kin.disarm(s)[1].kind is kin.RefusalKind.FAILED
    forced = ok(kin.disarm(s, force=True))
    assert not forced.armed and not forced.airborne and forced.body.position[2] == 0.0


def test_goto_needs_guided_and_flying() -> None:
    assert kin.goto(ok(kin.arm(kin.CopterState())), (5, 5, -10))[1].kind is kin.RefusalKind.FAILED
    s = flying()
    assert kin.goto(s, (math.nan, 0, -10))[1].kind is kin.RefusalKind.DENIED
    s = ok(kin.goto(s, (20.0, -5.0, -10.0)))
    assert s.target == (20.0, -5.0, -10.0)
    braked = ok(kin.set_mode(s, kin.CopterMode.BRAKE))
    assert kin.goto(braked, (0, 0, -10))[1].kind is kin.RefusalKind.FAILED


def test_land_touches_down_and_disarms_rtl_returns_home_first() -> None:
    s = ok(kin.goto(flying(), (30.0, 40.0, -10.0)))
    for _ in range(3000):
        s = kin.step(s, LIM, DT)
    assert s.body.position == (30.0, 40.0, -10.0)
    rtl = ok(kin.set_mode(s, kin.CopterMode.RTL))
    for _ in range(10_000):
        rtl = kin.step(rtl, LIM, DT)
        if not rtl.airborne:
            break
    assert rtl.body.position == (0.0, 0.0, 0.0) and not rtl.armed
    assert rtl.mode is kin.CopterMode.LAND
    land = ok(kin.set_mode(s, kin.CopterMode.LAND))
    for _ in range(10_000):
        land = kin.step(land, LIM, DT)
        if not land.airborne:
            break
    assert land.body.position == (30.0, 40.0, 0.0) and not land.armed


def test_failsafe_holds_position_and_keeps_the_mode_after_recovery() -> None:
    s = ok(kin.goto(flying(), (100.0, 0.0, -10.0)))
    for _ in range(100):  # 2 s: moving north
        s = kin.step(s, LIM, DT)
    assert s.body.velocity[0] > 1.0
    fs = kin.enter_failsafe(s)
    assert fs.failsafe and fs.mode is kin.CopterMode.BRAKE and fs.target == s.body.position
    for _ in range(1000):
        fs = kin.step(fs, LIM, DT)
    assert fs.body.position == s.body.position  # braked and came back to the hold point
    assert kin.enter_failsafe(fs) is fs
    back = kin.clear_failsafe(fs)
    assert not back.failsafe and back.mode is kin.CopterMode.BRAKE
    ground = kin.enter_failsafe(kin.CopterState())
    assert ground.failsafe and ground.mode is kin.CopterMode.STABILIZE


@pytest.mark.parametrize("mode", [kin.CopterMode.LAND, kin.CopterMode.RTL])
def test_failsafe_does_not_interrupt_a_landing_or_a_return(mode) -> None:
    """ArduPilot keeps landing when its GCS failsafe triggers; holding in BRAKE instead
    would hover until the battery ran out."""
    s = ok(kin.goto(flying(), (-20.0, 30.0, -10.0)))
    for _ in range(2000):
        s = kin.step(s, LIM, DT)
    s = ok(kin.set_mode(s, mode))
    fs = kin.enter_failsafe(s)
    assert fs.failsafe and fs.mode is mode and fs.target == s.target
    for _ in range(10_000):  # 200 s: home (RTL), then down
        fs = kin.step(fs, LIM, DT)
    assert not fs.airborne and not fs.armed and fs.body.position[2] == 0.0
    assert fs.body.position[:2] == ((0.0, 0.0) if mode is kin.CopterMode.RTL else (-20.0, 30.0))


def test_ground_does_not_move() -> None:
    s = ok(kin.arm(kin.CopterState()))
    assert kin.step(s, LIM, DT) == s


# -- geo mapping ----------------------------------------------------------------------------


def test_cell_to_ned_hand_worked() -> None:
    g = GeoFrame()
    assert g.cell_to_ned((0, 0)) == (0.0, 0.0)
    assert g.cell_to_ned((1, 0)) == (-5.0, 0.0)  # one row south
    assert g.cell_to_ned((0, 1)) == (0.0, 5.0)  # one column east
    g = GeoFrame(home_cell=(10, 20), cell_size_m=2.0)
    assert g.cell_to_ned((10, 20)) == (0.0, 0.0)
    assert g.cell_to_ned((9, 22)) == (2.0, 4.0)


def test_ned_to_cell_squares_are_half_open() -> None:
    g = GeoFrame()
    assert g.ned_to_cell(-2.49, 2.49) == (0, 0)
    assert g.ned_to_cell(-2.5, 0.0) == (1, 0)  # shared edge: larger row
    assert g.ned_to_cell(0.0, 2.5) == (0, 1)  # shared edge: larger col
    assert g.ned_to_cell(2.5, 0.0) == (0, 0)
    assert g.ned_to_cell(2.51, -2.51) == (-1, -1)


def test_every_cell_round_trips_through_ned_and_latlon() -> None:
    g = GeoFrame(home_cell=(6, 29))
    for row in range(64):
        for col in range(64):
            n, e = g.cell_to_ned((row, col))
            assert g.ned_to_cell(n + 2.4, e - 2.4) == (row, col)
            lat, lon = g.cell_to_latlon((row, col))
            assert g.latlon_to_cell(lat, lon) == (row, col)
            # the link sends degE7 integers: still the same cell, within a centimetre
            n2, e2 = g.latlon_to_ned(round(lat * 1e7) * 1e-7, round(lon * 1e7) * 1e-7)
            assert g.ned_to_cell(n2, e2) == (row, col)
            assert math.hypot(n2 - n, e2 - e) < 0.01


def test_latlon_hand_worked() -> None:
    g = GeoFrame()
    lat, lon = g.ned_to_latlon(5.0, 5.0)
    assert lat - 33.7756 == pytest.approx(math.degrees(5.0 / EARTH_RADIUS_M), rel=1e-9)
    assert lon + 84.3963 == pytest.approx(
        math.degrees(5.0 / (EARTH_RADIUS_M * math.cos(math.radians(33.7756)))), rel=1e-9)
    assert g.cell_to_latlon((1, 0))[0] < 33.7756  # row grows southwards


def test_geofence_is_the_map_edge() -> None:
    g = GeoFrame(map_shape=(64, 64))
    assert g.contains_ned(2.49, -2.49)
    assert g.contains_ned(2.5, 0.0)  # the northern edge of row 0 belongs to row 0
    assert not g.contains_ned(2.501, 0.0)
    assert not g.contains_ned(0.0, -2.501) and g.contains_ned(0.0, -2.5)
    assert not g.contains_ned(-63 * 5.0 - 2.5, 0.0)  # the southern edge belongs to row 64
    assert g.contains_ned(*g.cell_to_ned((63, 63)))
    assert not g.contains_ned(*g.cell_to_ned((64, 63)))
    assert not g.contains_ned(math.nan, 0.0) and not g.contains_ned(0.0, math.inf)


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"home_cell": (64, 0)}, "home_cell"),
    ({"map_shape": (0, 5)}, "map_shape"),
    ({"cell_size_m": 0.0}, "cell_size_m"),
    ({"cell_size_m": math.nan}, "cell_size_m"),
    ({"home_lat_deg": 91.0}, "home_lat_deg"),
    ({"home_lon_deg": -200.0}, "home_lon_deg"),
])
def test_bad_geo_frames_are_typed_errors(kwargs, field) -> None:
    with pytest.raises(GeoError, match=field):
        GeoFrame(**kwargs)


def test_pure_modules_import_no_transport() -> None:
    shared = Path(geo_module.__file__).parent
    pure = [Path(kin.__file__), *(shared / f for f in ("geo.py", "protocol.py", "endpoints.py"))]
    for path in pure:
        tree = ast.parse(path.read_text())
        imported = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import)
                    for a in n.names}
        imported |= {n.module.split(".")[0] for n in ast.walk(tree)
                     if isinstance(n, ast.ImportFrom) and n.module}
        assert not imported & {"pymavlink", "zenoh", "socket", "time", "random"}, path.name

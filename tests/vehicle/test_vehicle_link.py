"""The Sensor's flight client against simulated vehicles on loopback."""

from __future__ import annotations

import contextlib
import hashlib
import math
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from common.mavlink.geo import GeoFrame
from common.mavlink.protocol import CopterMode
from sensor.vehicle_link import (
    CommandRejectedError,
    CommandTimeoutError,
    HeartbeatTimeoutError,
    HomeMismatchError,
    MoveOutcome,
    TelemetryLostError,
    VehicleLink,
    VehicleLinkError,
)
from sim.vehicle.kinematics import KinematicLimits
from sim.vehicle.mavlink_vehicle import Vehicle, VehicleConfig, WallClock
from sim.vehicle.process import VehicleProcessError, client_endpoint, start_vehicle

pytestmark = pytest.mark.mavlink

SYSID = 3
GEO = GeoFrame()
KEY = hashlib.sha256(b"sensor 3").digest()


class Served:
    """A vehicle serving in a thread that a test can stop (to lose the link)."""

    def __init__(self, cfg: VehicleConfig, speedup: float, endpoint: str) -> None:
        self.vehicle = Vehicle(cfg, [endpoint], WallClock(speedup))
        self.stop_event = threading.Event()
        self.thread = threading.Thread(target=self.vehicle.serve, args=(self.stop_event,),
                                       daemon=True)
        self.thread.start()
        self.endpoint = client_endpoint(self.vehicle.endpoints[0])

    def stop(self) -> None:
        self.stop_event.set()
        self.thread.join(timeout=5)
        assert not self.thread.is_alive()


@pytest.fixture
def fleet() -> Iterator[Callable[..., tuple[Served, VehicleLink]]]:
    """``fleet(**config)`` -> (served vehicle, connected link); everything is closed after."""
    stack = contextlib.ExitStack()

    def _make(*, speedup: float = 20.0, link: dict[str, Any] | None = None,
              endpoint: str = "udpin:127.0.0.1:0", **cfg: Any) -> tuple[Served, VehicleLink]:
        cfg.setdefault("failsafe_timeout_s", None)
        served = Served(VehicleConfig(sysid=SYSID, **cfg), speedup, endpoint)
        stack.callback(served.vehicle.close)
        stack.callback(served.stop)
        opts: dict[str, Any] = {"ack_timeout": 0.5, "retries": 1, "telemetry_timeout": 1.0}
        opts.update(link or {})
        vl = VehicleLink(served.endpoint, sysid=SYSID, geo=opts.pop("geo", GEO), **opts)
        vl.connect()
        stack.callback(vl.close)
        return served, vl

    try:
        yield _make
    finally:
        stack.close()


def test_full_flight_senses_the_position_from_telemetry(fleet) -> None:
    served, link = fleet()
    up = link.start_flight(10.0)
    assert up.reached and up.position == (0, 0) and up.elapsed == pytest.approx(5.0, abs=0.3)
    assert link.telemetry.armed and link.telemetry.mode == CopterMode.GUIDED
    for cell in [(0, 1), (2, 3), (2, 3), (7, 0), (63, 63)]:
        res = link.goto_cell(cell, timeout=120.0)
        assert res.reached, res
        assert res.position == cell == link.position_cell()
        n, e, d = link.position_ned()
        cn, ce = GEO.cell_to_ned(cell)
        assert math.hypot(n - cn, e - ce) < 0.01 and d == -10.0
        # the vehicle itself agrees with its telemetry
        assert GEO.ned_to_cell(*served.vehicle.state.body.position[:2]) == cell
    down = link.land()
    assert down.reached and down.position == (63, 63)
    time.sleep(0.2)
    link.drain()
    assert not link.telemetry.armed and served.vehicle.state.body.position[2] == 0.0


def test_move_time_is_vehicle_time(fleet) -> None:
    _, link = fleet(speedup=40.0)
    link.start_flight(10.0)
    res = link.goto_cell((0, 20), timeout=60.0)  # 100 m: 100/5 + 5/2.5 = 22 s of flight
    assert res.reached and res.elapsed == pytest.approx(22.0, abs=0.5)


def test_geofence_refusal_is_reported_not_raised(fleet) -> None:
    served, link = fleet()
    link.start_flight(10.0)
    for cell in [(-1, 0), (0, 64), (64, 0)]:
        res = link.goto_cell(cell, timeout=5.0)
        assert res.outcome is MoveOutcome.REFUSED and "MAV_RESULT_DENIED" in res.detail
        assert "geofence" in res.detail and res.position == (0, 0)
    assert served.vehicle.state.target == (0.0, 0.0, -10.0)


def test_missed_move_reports_where_the_vehicle_actually_is(fleet) -> None:
    served, link = fleet(limits=KinematicLimits(max_speed_mps=1.0))
    link.start_flight(10.0)
    res = link.goto_cell((0, 30), timeout=20.0)  # 150 m at 1 m/s: hopeless in 20 s
    assert res.outcome is MoveOutcome.TIMEOUT and not res.reached
    assert res.elapsed == pytest.approx(20.0, abs=0.5)
    assert res.position is not None and res.position != (0, 30)
    assert 2 <= res.position[1] <= 5 and res.position[0] == 0  # ~19 m east: column 3 or 4
    assert res.position == link.position_cell()
    # the Sensor computes for a while (the socket buffer fills with old samples) and then
    # senses: the position is a fresh sample, not a stale one from the buffer
    time.sleep(1.5)
    east_sensed = link.position_ned()[1]
    east_vehicle = served.vehicle.state.body.position[1]
    assert east_vehicle > 40.0 and abs(east_sensed - east_vehicle) < 1.0


def test_command_failures_are_typed(fleet) -> None:
    _, link = fleet()
    link.wait_heartbeat(5.0)
    link.command(176, 1, CopterMode.LAND)  # MAV_CMD_DO_SET_MODE, custom mode LAND
    with pytest.raises(CommandRejectedError) as err:
        link.arm()
    assert err.value.result_name == "MAV_RESULT_FAILED" and "LAND" in str(err.value)
    with pytest.raises(CommandRejectedError, match="MAV_RESULT_UNSUPPORTED"):
        link.command(4242)
    with pytest.raises(VehicleLinkError):
        link.command(22, 0, 0, 0, 0, 0, 0, -3)  # NAV_TAKEOFF below ground: DENIED


def test_no_vehicle_means_bounded_typed_timeouts() -> None:
    from sim.vehicle.process import free_udp_port

    port = free_udp_port()
    link = VehicleLink(f"udpout:127.0.0.1:{port}", sysid=SYSID, geo=GEO, ack_timeout=0.2,
                       retries=2, heartbeat_period=None, telemetry_timeout=0.3)
    link.connect()
    try:
        t0 = time.monotonic()
        with pytest.raises(HeartbeatTimeoutError, match="no HEARTBEAT"):
            link.wait_heartbeat(0.6)
        with pytest.raises(CommandTimeoutError, match="3 attempts"):
            link.arm()
        with pytest.raises(TelemetryLostError):
            link.position_cell()
        assert time.monotonic() - t0 < 2.5
    finally:
        link.close()


def test_link_lost_mid_move(fleet) -> None:
    served, link = fleet(limits=KinematicLimits(max_speed_mps=1.0))
    link.start_flight(10.0)
    threading.Timer(0.3, served.stop).start()
    t0 = time.monotonic()
    res = link.goto_cell((0, 30), timeout=1000.0)
    assert res.outcome is MoveOutcome.LINK_LOST and "no position telemetry" in res.detail
    assert res.position is not None and res.position[0] == 0  # the last known cell
    assert time.monotonic() - t0 < 3.0


def test_home_mismatch_is_detected(fleet) -> None:
    _, link = fleet(link={"geo": GeoFrame(home_lat_deg=48.0)})
    link.wait_heartbeat(5.0)
    with pytest.raises(HomeMismatchError, match="home"):
        link.check_home()


def test_heartbeats_keep_the_failsafe_quiet_while_the_sensor_computes(fleet) -> None:
    served, link = fleet(failsafe_timeout_s=0.5, link={"heartbeat_period": 0.15})
    link.start_flight(10.0)
    time.sleep(1.2)  # the Sensor thinks; the heartbeat thread keeps talking
    assert served.vehicle.stats.failsafes == 0
    assert link.goto_cell((1, 1), timeout=30).reached


def test_a_silent_sensor_triggers_the_failsafe_and_recovers(fleet) -> None:
    served, link = fleet(failsafe_timeout_s=0.4, link={"heartbeat_period": None})
    link.start_flight(10.0)
    time.sleep(1.0)
    assert served.vehicle.stats.failsafes == 1
    link.drain()
    assert link.telemetry.system_status == 5 and link.telemetry.mode == CopterMode.BRAKE
    assert any(t.startswith("Failsafe") for t in link.statustexts)
    res = link.goto_cell((1, 0), timeout=30)  # DO_REPOSITION's change-mode flag: GUIDED again
    assert res.reached and served.vehicle.state.mode is CopterMode.GUIDED


def test_signing_between_sensor_and_vehicle(fleet) -> None:
    served, link = fleet(signing_key=KEY, link={"signing_key": KEY})
    assert link.start_flight(5.0).reached
    wrong = VehicleLink(served.endpoint, sysid=SYSID, geo=GEO, ack_timeout=0.2, retries=1,
                        signing_key=hashlib.sha256(b"not it").digest(), heartbeat_period=None)
    unsigned = VehicleLink(served.endpoint, sysid=SYSID, geo=GEO, ack_timeout=0.2, retries=1,
                           heartbeat_period=None, source_system=254)
    for other in (wrong, unsigned):
        other.connect()
    try:
        # the wrong key: the vehicle's signed heartbeats fail its check too
        with pytest.raises(HeartbeatTimeoutError):
            wrong.wait_heartbeat(0.5)
        assert wrong.bad_packets > 0
        # unsigned: it can read the (signed) telemetry but its commands are dropped
        unsigned.wait_heartbeat(2.0)
        with pytest.raises(CommandTimeoutError):
            unsigned.command(400, 0, 21196)  # a forced disarm in the air, never executed
    finally:
        wrong.close()
        unsigned.close()
    assert served.vehicle.state.armed and served.vehicle.stats.bad_signature >= 2
    assert link.goto_cell((1, 2), timeout=30).reached


def _lockstep_mission(endpoint: str, sysid: int) -> tuple[list, list]:
    seen: list[tuple[str, dict[str, Any]]] = []

    def hook(msg: Any) -> None:
        if msg.get_type() not in ("COMMAND_ACK",):
            seen.append((msg.get_type(), msg.to_dict()))

    results = []
    with VehicleLink(endpoint, sysid=sysid, geo=GEO, lockstep=True, ack_timeout=1.0) as link:
        link.wait_heartbeat(10.0)
        link.message_hook = hook  # from here on every message must repeat exactly
        results.append(link.start_flight(10.0))
        for cell in [(0, 2), (3, 3), (4, 1), (-1, 5), (4, 2)]:
            results.append(link.goto_cell(cell, timeout=6.0))
        results.append(link.goto_cell((30, 30), timeout=4.0))  # a missed move, deterministic
        results.append(link.land())
    return results, seen


@pytest.mark.system
def test_lockstep_subprocess_missions_repeat_exactly() -> None:
    runs = []
    for _ in range(2):
        with start_vehicle(sysid=SYSID, extra_args=["--lockstep"]) as vp:
            runs.append(_lockstep_mission(vp.endpoint, SYSID))
    (res1, seen1), (res2, seen2) = runs
    assert res1 == res2
    outcomes = [r.outcome for r in res1]
    assert outcomes == [MoveOutcome.REACHED] * 4 + [MoveOutcome.REFUSED, MoveOutcome.REACHED,
                                                    MoveOutcome.TIMEOUT, MoveOutcome.REACHED]
    assert res1[-2].elapsed == 4.0 and res1[-2].position != (30, 30)
    assert len(seen1) > 200 and seen1 == seen2


@pytest.mark.system
def test_start_vehicle_over_tcp_and_stop_cleanly() -> None:
    vp = start_vehicle(sysid=9, transport="tcp", extra_args=["--speedup", "20"])
    try:
        assert vp.endpoint.startswith("tcp:127.0.0.1:") and vp.alive()
        with VehicleLink(vp.endpoint, sysid=9, geo=GEO) as link:
            assert link.start_flight(5.0).reached
            assert link.goto_cell((2, 2), timeout=30).reached
    finally:
        assert vp.stop() == 0
    assert not vp.alive()


@pytest.mark.system
def test_start_vehicle_reports_a_bad_start() -> None:
    t0 = time.monotonic()
    with pytest.raises(VehicleProcessError, match="exited with status 2"):
        start_vehicle(sysid=1, extra_args=["--cell-size", "-1"])
    with pytest.raises(VehicleProcessError, match="transport"):
        start_vehicle(sysid=1, transport="serial")
    assert time.monotonic() - t0 < 15


def test_acks_meant_for_another_ground_station_are_not_taken() -> None:
    """A watching ground station's command acks reach every udpin client; the link must
    only take the acks addressed to itself (or broadcast)."""
    from common.mavlink import ml

    vehicle_side = ml.MAVLink(None, srcSystem=SYSID, srcComponent=1)
    link = VehicleLink("udpout:127.0.0.1:9", sysid=SYSID, geo=GEO)  # never connected
    for target, queued in [((254, 190), 0), ((255, 191), 0), ((255, 190), 1), ((0, 0), 2)]:
        raw = ml.MAVLink_command_ack_message(400, 0, 0, 0, *target).pack(vehicle_side)
        (msg,) = ml.MAVLink(None).parse_buffer(bytearray(raw))
        link._absorb(msg)
        assert len(link._acks) == queued


def test_fly_vehicle_signs_for_a_signed_vehicle(tmp_path) -> None:
    """`tde sensor --vehicle-signing-key-file`: the Sensor's link flies a vehicle started
    with the same key; without it the vehicle ignores the Sensor."""
    from common.errors import TdeError
    from common.mavlink.endpoints import signing_key_from_text
    from common.mission import Mission
    from common.world import World
    from sensor.vehicle_body import fly_vehicle, land_vehicle

    keyfile = tmp_path / "v.key"
    keyfile.write_text("drone one passphrase\n")
    mission, start = Mission(), (20, 20)
    world = World(mission.grid, actor_view=5, sensor_view=7)
    args = ["--signing-key-file", str(keyfile), "--lockstep", "--home-cell", "20,20"]
    with start_vehicle(sysid=1, extra_args=args) as v:
        link, body = fly_vehicle(v.endpoint, mission, 1, world, start,
                                 signing_key=signing_key_from_text(keyfile.read_text()))
        try:
            assert link.position_cell() == body.position() == start and link.telemetry.armed
        finally:
            land_vehicle(link)
    with start_vehicle(sysid=1, extra_args=args) as v, pytest.raises(TdeError):
        fly_vehicle(v.endpoint, mission, 1, world, start)  # unsigned: refused


@pytest.mark.system
def test_the_example_in_the_docs_runs() -> None:
    """docs/vehicle.md's headline VehicleLink example, exactly as written (its move of
    148 m needs 31.6 vehicle seconds: a 30 s timeout missed it)."""
    from pathlib import Path

    doc = (Path(__file__).parents[2] / "docs" / "vehicle.md").read_text()
    section = doc[doc.index("## The Sensor's client"):]
    code = section[section.index("```python\n") + 10:section.index("```\n", 10)]
    assert "goto_cell((6, 29)" in code
    namespace: dict[str, Any] = {}
    exec(compile(code, "docs/vehicle.md", "exec"), namespace)
    assert namespace["res"].reached and namespace["cell"] == (6, 29)
    assert namespace["res"].elapsed == pytest.approx(31.6, abs=0.3)


def test_a_long_refusal_reason_reaches_the_link_whole(fleet) -> None:
    """The vehicle's reason for refusing a TDE_STEP past 24.8 days is 95 characters: it
    arrives as chunked STATUSTEXTs and the link's error carries all of it."""
    from common.mavlink.protocol import MAX_LOCKSTEP_MS

    served, link = fleet(lockstep=True, physics_dt_s=1.0, link={"lockstep": True})
    link.wait_heartbeat(5.0)
    served.vehicle.steps = MAX_LOCKSTEP_MS // 1000
    with pytest.raises(CommandRejectedError) as e:
        link.advance(1.0)
    assert str(e.value).endswith("TDE_STEP refused with MAV_RESULT_DENIED: TDE_STEP to "
                                 "2147484000 ms is past the 2147483647 ms (24.8 days) an ack "
                                 "can carry; restart the vehicle")


def test_a_link_without_the_key_of_a_signed_vehicle_gets_a_hint(fleet) -> None:
    """It used to report only "no HEARTBEAT ... within 10 s" (lockstep: the signed vehicle
    ignores the unsigned requests and so sends nothing) or a bare command timeout."""
    _, lockstep = fleet(lockstep=True, signing_key=KEY, link={"lockstep": True})
    with pytest.raises(HeartbeatTimeoutError, match="--vehicle-signing-key-file"):
        lockstep.wait_heartbeat(1.0)
    _, realtime = fleet(signing_key=KEY, link={"retries": 0})
    realtime.wait_heartbeat(3.0)  # signed heartbeats are readable without the key
    with pytest.raises(CommandTimeoutError, match="the vehicle signs its messages, so it "
                                                  "ignores unsigned requests"):
        realtime.check_home()
    _, wrong = fleet(signing_key=KEY, link={"signing_key": hashlib.sha256(b"x").digest()})
    with pytest.raises(HeartbeatTimeoutError, match="failed the signature check"):
        wrong.wait_heartbeat(1.0)
    _, unsigned = fleet(link={"retries": 0})
    unsigned.wait_heartbeat(3.0)
    with pytest.raises(CommandRejectedError):  # an unsigned vehicle: no hint where none fits
        unsigned.command(4242)

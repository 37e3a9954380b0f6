"""The Sensor process loop: :class:`~sensor.node.SensorNode` on a bus, until the mission ends.

:func:`run_sensor` is transport-free (any :class:`~common.transport.bus.Bus`: Zenoh in
``tde sensor``, the in-memory hub in tests) and builds the node logic as every runner
does (:meth:`~sensor.node.SensorLogic.for_method`), so a lossless distributed run gives
the in-process result bit for bit. Bodies: :class:`common.world.SimulatedSensorBody`
(direct kinematics) or :class:`sensor.vehicle_body.VehicleBody`, a MAVLink copter through
:class:`~sensor.vehicle_link.VehicleLink` (lockstep: deterministic).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from common.codebook import Codebook, default_codebook
from common.codec import PayloadFormat
from common.grid import Cell
from common.messages import (
    ACTOR_PRESENCE_KEY,
    MessageError,
    PlanMessage,
    sensor_key,
)
from common.methods import method
from common.mission import Mission
from common.transport.bus import Bus, ForwardingBus
from common.transport.clock import Clock, SystemClock
from common.transport.id_claims import Claim, claim_id
from common.transport.link_model import (
    LinkBudget,
    LinkChange,
    LinkSchedule,
    ThrottledBus,
    TokenBucketLink,
)
from common.world import BodyError, SimulatedSensorBody
from sensor.node import SensorLogic, SensorNode
from sensor.runtime_log import PROGRESS_EVERY, gave_up, note_round
from sensor.vehicle_body import VehicleBody

log = logging.getLogger("tde.sensor")

@dataclass
class SensorRound:
    """What one handled plan produced (positions as [row, col])."""

    t: int
    theta: int
    body_bits: int
    payload_bytes: int
    position: list[int]
    compute_s: float


@dataclass
class SensorReport:
    """The Sensor's own account of the mission (written to ``--stats`` as JSON)."""

    sensor_id: int
    outcome: str = "running"  # done | stopped | actor_lost
    rounds: list[SensorRound] = field(default_factory=list)
    rejected_plans: int = 0
    diagnosis: list[str] = field(default_factory=list)  # why no Actor came (TLS probe)
    stale_plans: int = 0  # plans of a round already passed, dropped
    thetas_allowed: list[int] = field(default_factory=list)
    link: dict[str, Any] | None = None
    wire: dict[str, int] = field(default_factory=dict)
    vehicle: dict[str, Any] | None = None

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        out["body_bits_total"] = sum(r.body_bits for r in self.rounds)
        out["payload_bytes_total"] = sum(r.payload_bytes for r in self.rounds)
        return out


# ------------------------------------------------------------------ node logic
def allowed_thetas(mission: Mission, sensor_id: int, codebook: Codebook) -> tuple[int, ...] | None:
    """The templates Sensor ``sensor_id`` may choose: the method's, cut to its link budget.

    None means the whole codebook (what the in-process simulator passes).
    """
    base = method(mission.method).thetas
    link = mission.link_of(sensor_id)
    limit = link.max_payload_bits()
    if not link.fit_templates or limit is None:
        return base
    fmt = PayloadFormat.from_params(mission.run_params())
    pool = base or tuple(codebook.thetas)
    fits = tuple(t for t in pool if 8 * fmt.payload_bytes(codebook.template(t).k) <= limit)
    if not fits:
        raise BodyError(f"Sensor {sensor_id}: no template fits its link budget of {limit} bits")
    return fits


def sensor_logic(mission: Mission, sensor_id: int, codebook: Codebook | None = None
                 ) -> tuple[SensorLogic, Cell]:
    """Sensor ``sensor_id``'s node logic and start: :meth:`SensorLogic.for_method` with the
    templates cut to its link budget (:func:`allowed_thetas`)."""
    codebook = codebook or default_codebook()
    start = mission.sensor_starts()[sensor_id]
    logic = SensorLogic.for_method(
        method(mission.method, direction=mission.direction), sensor_id, start,
        mission.run_params(), codebook, mission.grid.shape,
        thetas=allowed_thetas(mission, sensor_id, codebook))
    return logic, start


# ------------------------------------------------------------------ bodies
SimulatedBody = SimulatedSensorBody  # direct kinematics on the mission map
# VehicleBody (a MAVLink copter), fly_vehicle, land_vehicle: sensor/vehicle_body.py


# ------------------------------------------------------------------ the loop
class _MeteredBus(ForwardingBus):
    """Passes everything on; remembers when the node last published (for compute times)."""

    def __init__(self, inner: Bus) -> None:
        super().__init__(inner)
        self.last_publish: float | None = None

    def publish(self, key: str, payload: bytes) -> None:
        self.last_publish = time.perf_counter()
        self.inner.publish(key, payload)


def _plan_round(data: bytes) -> int | None:
    try:
        return PlanMessage.decode(data).t
    except MessageError:
        return None


def run_sensor(
    mission: Mission,
    sensor_id: int,
    bus: Bus,
    body: Any,
    *,
    logic: SensorLogic | None = None,
    stop: threading.Event | None = None,
    poll_s: float = 0.05,
    on_ready: Any = None,
    diagnose: Callable[[], Iterable[str]] | None = None,
    clock: Clock | None = None,
    dialled: Sequence[str] = (),
    progress_every: int = PROGRESS_EVERY,
) -> SensorReport:
    """Serve the mission as Sensor ``sensor_id`` on ``bus`` with ``body`` until it ends.

    Node logic from :func:`sensor_logic` unless ``logic`` is given; the uplink ``s/<id>``
    through the mission's link budget (:func:`_shaped_uplink`); the presence token
    ``l/s/<id>`` declared after subscribing to the plans (an Actor that sees it reaches
    the subscriber); then each plan is handled by :meth:`SensorNode.handle` (sense,
    encode, publish, move). It stops on the done plan, on ``stop`` (SIGINT/SIGTERM), when
    the Actor's token ``l/a`` has been gone ``actor_lost_s``, or when no Actor came within
    ``join_timeout_s``. A round's compute time: from taking the plan out of the inbox to
    handing the payload to the bus, wall seconds (``tde bench round`` subtracts it).

    The caller owns (and closes) ``bus``; everything published here is flushed before
    returning. ``on_ready()`` is called once the token is out. ``diagnose()`` (``tde
    sensor``: a TLS probe) runs once, in a background thread, when no Actor has appeared
    for :func:`diagnose_after_s`; its lines are logged and kept in ``report.diagnosis``
    unless the Actor appeared meanwhile. ``clock`` times the waits and the link budget
    (default: the system's; a :class:`~common.transport.clock.VirtualClock` in tests).
    ``dialled``, ``progress_every``: for the log lines only (:mod:`sensor.runtime_log`).
    """
    stop = stop or threading.Event()
    clock = clock or SystemClock()
    if logic is None:
        logic, _ = sensor_logic(mission, sensor_id)
    report = SensorReport(sensor_id=sensor_id, thetas_allowed=list(logic.encoder.thetas))
    shaper, throttled = _shaped_uplink(mission, sensor_id, bus, clock)
    metered = _MeteredBus(throttled or bus)
    node = SensorNode(logic, metered, body)
    claim = claim_id(bus, sensor_id, claim_grace_s(mission))  # SensorIdTakenError: held
    log.info("sensor %d: ready (%s policy, templates %s)", sensor_id, logic.policy,
             list(logic.encoder.thetas))
    if on_ready is not None:
        on_ready()
    try:
        report.outcome = _serve(mission, bus, node, metered, throttled, report, stop, poll_s,
                                diagnose, clock, claim, dialled, progress_every)
    finally:
        if throttled is not None:
            throttled.flush(2.0)
            throttled.scheduler.close()
        bus.flush(1.0)
    _finish_report(report, node, shaper, mission.link_of(sensor_id), bus,
                   throttled.schedule if throttled is not None else None)
    return report


def _finish_report(report: SensorReport, node: SensorNode, shaper: TokenBucketLink | None,
                   link_cfg: Any, bus: Bus, schedule: LinkSchedule | None = None) -> None:
    """What the node rejected, its link's counters, its wire counts, its vehicle's report."""
    report.rejected_plans = node.rejected
    report.stale_plans = node.stale
    if shaper is not None:
        report.link = {**asdict(shaper.counters()), "budget": asdict(link_cfg)}
        if schedule is not None:  # what the link did while each drop/rate fault was on
            report.link["faults"] = schedule.report()
    report.wire = _wire_counts(bus, node.key)
    if isinstance(node.body, VehicleBody):
        report.vehicle = node.body.report()


def _shaped_uplink(mission: Mission, sensor_id: int, bus: Bus, clock: Clock
                   ) -> tuple[TokenBucketLink | None, ThrottledBus | None]:
    """The token bucket of ``s/<id>`` and the bus through it, when its link is throttled
    or the mission has ``drop``/``rate`` faults for this Sensor (a :class:`LinkSchedule`,
    losses drawn from a Generator seeded with the mission's seed and the Sensor id)."""
    link_cfg = mission.link_of(sensor_id)
    faults = mission.link_faults(sensor_id)
    if not link_cfg.throttled and not faults:
        return None, None
    shaper = TokenBucketLink(link_cfg.budget() or LinkBudget(), clock=clock.now)
    changes = [LinkChange(name=f"fault #{f.index}", first=f.round, last=f.until_round,
                          loss=(f.percent or 0.0) / 100, budget=(link.budget() or LinkBudget())
                          if f.kind == "rate" else None) for f, link in faults]
    schedule = (LinkSchedule(shaper, changes, np.random.default_rng([mission.seed, sensor_id]))
                if changes else None)
    return shaper, ThrottledBus(bus, {sensor_key(sensor_id): shaper}, clock.now,
                                schedule=schedule)


#: Seconds without any Actor before a Sensor diagnoses its links (``diagnose``).
DIAGNOSE_AFTER_S = 5.0
#: How long a Sensor giving up waits for a diagnosis still running, seconds.
DIAGNOSIS_WAIT_S = 10.0


def claim_grace_s(mission: Mission) -> float:
    """How long a refused Sensor waits for its id's holder to go (two leases and 1 s)."""
    return 2 * mission.network.lease_ms / 1000 + 1.0


def diagnose_after_s(mission: Mission) -> float:
    """How long a Sensor waits for a first Actor before it diagnoses its links, seconds:
    :data:`DIAGNOSE_AFTER_S`, or half the join timeout when that is shorter."""
    return min(DIAGNOSE_AFTER_S, 0.5 * mission.join_timeout_s)


def _diagnosis(sid: int, diagnose: Callable[[], Iterable[str]], report: SensorReport,
               actor_here: Callable[[], bool]) -> None:
    """Log and keep each line of ``diagnose()`` as it comes, unless the Actor has appeared
    meanwhile (then the lines describe a wait that is over: dropped)."""
    try:
        for line in diagnose():
            if actor_here():
                break
            log.warning("sensor %d: no Actor yet; %s", sid, line)
            report.diagnosis.append(line)
    except Exception as e:  # a diagnosis must never stop the Sensor
        log.warning("sensor %d: link diagnosis failed: %s", sid, e)


def _join(thread: threading.Thread, stop: threading.Event, timeout: float) -> None:
    """Wait up to ``timeout`` s for ``thread``, or until ``stop`` is set."""
    deadline = time.monotonic() + timeout
    while thread.is_alive() and not stop.is_set() and time.monotonic() < deadline:
        thread.join(timeout=0.05)


def _serve(mission: Mission, bus: Bus, node: SensorNode, metered: _MeteredBus,
           throttled: ThrottledBus | None, report: SensorReport, stop: threading.Event,
           poll_s: float, diagnose: Callable[[], Iterable[str]] | None,
           clock: Clock, claim: Claim, dialled: Sequence[str], every: int) -> str:
    sid = node.logic.sensor_id
    actor_seen = False
    began = lost_since = clock.now()  # not seen yet counts as lost since start
    probe: threading.Thread | None = None
    while not stop.is_set():
        msg = clock.receive(node.plans, poll_s)
        if not claim.holds(clock.now()):  # the Actor saw another Sensor with this id first
            continue
        if msg is None:
            if bus.alive(ACTOR_PRESENCE_KEY):
                actor_seen, lost_since = True, None
                continue
            if lost_since is None:
                lost_since = clock.now()
            if (diagnose is not None and not actor_seen
                    and clock.now() - began > diagnose_after_s(mission)):
                probe = threading.Thread(
                    target=_diagnosis, name=f"sensor{sid}-diagnosis", daemon=True,
                    args=(sid, diagnose, report, lambda: bus.alive(ACTOR_PRESENCE_KEY)))
                probe.start()
                diagnose = None
            limit = mission.actor_lost_s if actor_seen else mission.join_timeout_s
            if clock.now() - lost_since > limit:
                log.warning("sensor %d: %s; stopping", sid, gave_up(actor_seen, limit, dialled))
                if probe is not None:  # its findings belong in the report
                    _join(probe, stop, DIAGNOSIS_WAIT_S)
                return "actor_lost"
            continue
        actor_seen, lost_since = True, None
        t = _plan_round(msg.payload)
        if throttled is not None and t is not None:
            throttled.begin_round(t)
        started = time.perf_counter()
        metered.last_publish = None
        step = node.handle(msg.payload)
        if node.done:
            log.info("sensor %d: mission over after %d rounds", sid, len(report.rounds))
            return "done"
        if step is None:
            continue
        sent = metered.last_publish or time.perf_counter()
        report.rounds.append(SensorRound(
            t=step.t, theta=step.theta, body_bits=step.body_bits,
            payload_bytes=len(step.payload), position=list(step.position),
            compute_s=sent - started,
        ))
        note_round(sid, report.rounds, every)
        log.debug("sensor %d: round %d theta=%d %d bits", sid, step.t, step.theta,
                  step.body_bits)
    return "stopped"


def _wire_counts(bus: Bus, key: str) -> dict[str, int]:
    """Zenoh-level counts of the uplink key, when the bus keeps them (ZenohBus)."""
    sent = getattr(bus, "sent_messages", None)
    if sent is None:
        return {}
    payload = int(bus.sent_payload_bytes[key])  # type: ignore[attr-defined]
    framing = int(bus.sent_framing_bytes[key])  # type: ignore[attr-defined]
    return {"messages": int(sent[key]), "payload_bytes": payload, "framing_bytes": framing,
            "zenoh_bytes": payload + framing}

"""One episode in-process: the node logic of the Actor and the Sensors over an in-memory bus.

Lockstep rounds ``t = 0, 1, ...`` (the same protocol as the distributed runtime):
the Actor publishes its plan of round t (pi*_t, u^s_t); every Sensor that is
still active (``t <= T``, so each Sensor sends ``T + 1`` payloads) senses,
encodes, publishes and moves; the Actor takes the round's payloads, moves one
cell along pi*_t and records its new view. The episode ends at the goal or at
the step cap ``max_actor_steps`` (a failure, reported as such).

The accumulated cost is C = sum of c_eps(p) over the cells the Actor occupied,
the start included and duplicates counted, evaluated on the true map.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from actor.diagnosis import RoundDiagnosis, diagnose_round
from actor.node import ActorLogic
from actor.planner import path_cost
from actor.result import EpisodeResult, RoundRecord
from common.codebook import Codebook, default_codebook
from common.codec import PayloadFormat
from common.grid import Cell, GridMap
from common.messages import PLAN_KEY, PlanMessage
from common.methods import Method, SensorPolicy, square_route
from common.params import Params
from common.transport.bus import InMemoryHub
from common.world import SimulatedSensorBody, World
from sensor.node import SensorLogic, SensorNode


def sensor_fleet(
    method: Method, params: Params, codebook: Codebook, grid: GridMap,
    starts: Sequence[Cell],
) -> list[tuple[SensorLogic, Cell]]:
    """Node logic for Sensors 1..n at ``starts`` (ids start at 1), as ``method`` drives them."""
    fmt = PayloadFormat.from_params(params)
    view = codebook.window[0]
    fleet = []
    for i, start in enumerate(starts, start=1):
        route = (
            square_route(start, params.T, grid.shape, view, method.direction,
                         speed=params.sensor_speed)
            if method.sensor_policy is SensorPolicy.PREDEFINED else ()
        )
        logic = SensorLogic(
            sensor_id=i, params=params, codebook=codebook, fmt=fmt, map_shape=grid.shape,
            policy=method.sensor_policy, route=route, thetas=method.thetas,
        )
        fleet.append((logic, start))
    return fleet


@dataclass
class EpisodeSetup:
    """One in-process episode before its first round: the world, the in-memory bus, the
    Sensors' nodes and the Actor's node logic (what every in-process runner starts from)."""

    params: Params  # with the method's transmit_variance
    world: World
    hub: InMemoryHub
    actor_bus: object
    uplink: object
    nodes: list[SensorNode]
    actor: ActorLogic


def episode_setup(grid: GridMap, params: Params, method: Method, starts: Sequence[Cell],
                  codebook: Codebook) -> EpisodeSetup:
    """The world, bus, Sensor nodes at ``starts`` and Actor of one episode of ``method``."""
    params = params.replace(transmit_variance=method.transmit_variance)
    fmt = PayloadFormat.from_params(params)
    world = World(grid, actor_view=params.actor_view, sensor_view=params.sensor_view,
                  sensor_speed=params.sensor_speed)
    hub = InMemoryHub()
    actor_bus = hub.bus("actor")
    uplink = actor_bus.subscribe("s/*", capacity=4096)
    nodes = [
        SensorNode(logic, hub.bus(f"sensor{logic.sensor_id}"), SimulatedSensorBody(world, start))
        for logic, start in sensor_fleet(method, params, codebook, grid, list(starts))
    ]
    actor = ActorLogic(
        params=params, codebook=codebook, fmt=fmt, map_shape=grid.shape,
        selection=method.selection,
        sensor_starts={n.logic.sensor_id: n.body.position() for n in nodes},
    )
    return EpisodeSetup(params, world, hub, actor_bus, uplink, nodes, actor)


def run_episode(
    grid: GridMap,
    params: Params,
    method: Method,
    sensor_starts: Sequence[Cell] = (),
    *,
    codebook: Codebook | None = None,
    record: bool = False,
    diagnose: bool = False,
) -> EpisodeResult:
    """Run one episode of ``method`` with Sensors at ``sensor_starts`` (empty: Uninformed).

    ``record`` keeps each round's positions and plan (figures); ``diagnose`` also
    compares each round's plan with the true map (:mod:`actor.diagnosis`)."""
    codebook = codebook or default_codebook()
    starts = list(sensor_starts) if method.name != "uninformed" else []
    setup = episode_setup(grid, params, method, starts, codebook)
    params, world, actor_bus, uplink, nodes, actor = (
        setup.params, setup.world, setup.actor_bus, setup.uplink, setup.nodes, setup.actor)
    actor.observe(*world.actor_observation(params.start))
    downlink = 0
    rounds: list[RoundRecord] = []
    diags: list[RoundDiagnosis] = []
    misled, hidden = set(), set()
    t = 0
    while not actor.at_goal and t < params.max_actor_steps:
        active = [n.logic.sensor_id for n in nodes] if t <= params.T else []
        plan = actor.plan(t, active)
        if record:
            rounds.append(RoundRecord(t, actor.position, plan.path,
                                      {n.logic.sensor_id: n.body.position() for n in nodes}))
        if diagnose:
            rd, bad, hid = diagnose_round(
                t, actor.path, actor.plan_values, grid.values, actor.sensor_informed(),
                params.goal, a=params.a, eps=params.eps, connectivity=params.connectivity)
            diags.append(rd)
            misled.update(bad.tolist())
            hidden.update(hid.tolist())
        if active:
            data = plan.encode()
            actor_bus.publish(PLAN_KEY, data)
            downlink += len(data) * len(nodes)
            for node in nodes:
                node.poll()
            for msg in uplink.drain():
                actor.receive(msg.key, msg.payload)
            actor.close_round()
        actor.observe(*world.actor_observation(actor.advance()))
        t += 1
    if nodes and t <= params.T:
        actor_bus.publish(PLAN_KEY, PlanMessage(t=t, path=(), actions={}, done=True).encode())
        for node in nodes:
            node.poll()
    for bus in [actor_bus, *(n.bus for n in nodes)]:
        bus.close()
    stats = actor.stats
    return EpisodeResult(
        method=method.name,
        goal=params.goal,
        reached_goal=actor.at_goal,
        cost=path_cost(grid.values, actor.trajectory, a=params.a, eps=params.eps),
        steps=t,
        actor_path=list(actor.trajectory),
        bits_per_sensor={n.logic.sensor_id: int(stats.body_bits[n.logic.sensor_id])
                         for n in nodes},
        # where each Sensor sensed, one cell per payload: what the Actor of the distributed
        # runtime knows from the payload headers (the move after the last one is not seen)
        sensor_trajectories={n.logic.sensor_id: [st.position for st in n.steps]
                             or [n.body.trajectory[0]] for n in nodes},
        sensor_starts={n.logic.sensor_id: n.body.trajectory[0] for n in nodes},
        thetas={n.logic.sensor_id: [s.theta for s in n.steps] for n in nodes},
        uplink_bytes=int(sum(stats.payload_bytes.values())),
        downlink_bytes=downlink,
        rejected=sum(v for k, v in stats.verdicts.items() if k.value != "accepted"),
        rounds=rounds,
        estimate=actor.estimate() if record else None,
        uncertainty=actor.uncertainty() if record else None,
        diagnosis=diags,
        misled_cells=np.array(sorted(misled), dtype=np.int64) if diagnose else None,
        hidden_cells=np.array(sorted(hidden), dtype=np.int64) if diagnose else None,
    )

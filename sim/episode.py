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
from actor.result import EpisodeResult
from actor.rounds import ActorNode, Exchange, run_rounds
from common.codebook import Codebook, default_codebook
from common.grid import Cell, GridMap
from common.messages import PlanMessage
from common.methods import Method
from common.params import Params
from common.transport.bus import Inbox, InMemoryHub
from common.world import SimulatedSensorBody, World
from sensor.node import SensorLogic, SensorNode


def sensor_fleet(
    method: Method, params: Params, codebook: Codebook, grid: GridMap,
    starts: Sequence[Cell],
) -> list[tuple[SensorLogic, Cell]]:
    """Node logic for Sensors 1..n at ``starts`` (ids start at 1), as ``method`` drives them."""
    return [(SensorLogic.for_method(method, i, start, params, codebook, grid.shape), start)
            for i, start in enumerate(starts, start=1)]


@dataclass
class EpisodeSetup:
    """One in-process episode before its first round: the world, the in-memory bus, the
    Sensors' nodes and the Actor's node (what every in-process runner starts from)."""

    params: Params  # with the method's transmit_variance
    world: World
    hub: InMemoryHub
    uplink: Inbox
    nodes: list[SensorNode]
    node: ActorNode

    @property
    def actor(self) -> ActorLogic:
        return self.node.logic

    def close(self) -> None:
        for bus in [self.node.bus, *(n.bus for n in self.nodes)]:
            bus.close()


def episode_setup(grid: GridMap, params: Params, method: Method, starts: Sequence[Cell],
                  codebook: Codebook) -> EpisodeSetup:
    """The world, bus, Sensor nodes at ``starts`` and Actor of one episode of ``method``."""
    params = params.replace(transmit_variance=method.transmit_variance)
    world = World(grid, actor_view=params.actor_view, sensor_view=params.sensor_view,
                  sensor_speed=params.sensor_speed)
    hub = InMemoryHub()
    actor_bus = hub.bus("actor")
    uplink = actor_bus.subscribe("s/*", capacity=4096)
    nodes = [
        SensorNode(logic, hub.bus(f"sensor{logic.sensor_id}"), SimulatedSensorBody(world, start))
        for logic, start in sensor_fleet(method, params, codebook, grid, list(starts))
    ]
    node = ActorNode.build(grid, params, method,
                           {n.logic.sensor_id: n.body.position() for n in nodes}, actor_bus,
                           codebook=codebook)
    return EpisodeSetup(params, world, hub, uplink, nodes, node)


class InProcessExchange(Exchange):
    """The in-memory round: the plan goes out, every Sensor handles it in turn (sense,
    encode, publish, move), the Actor takes every payload waiting. Sensors take part in
    rounds ``t <= T`` (so each sends ``T + 1`` payloads); the done plan ends them."""

    def __init__(self, setup: EpisodeSetup) -> None:
        self.setup = setup
        self.ids = [n.logic.sensor_id for n in setup.nodes]

    def active(self, t: int) -> list[int]:
        return list(self.ids) if t <= self.setup.params.T else []

    def sensor_positions(self, node: ActorNode) -> dict[int, Cell]:
        return {n.logic.sensor_id: n.body.position() for n in self.setup.nodes}

    def exchange(self, node: ActorNode, plan: PlanMessage, active: list[int]) -> None:
        if not active:
            return
        node.publish_plan(plan, len(active))
        for sensor in self.setup.nodes:
            sensor.poll()
        for msg in self.setup.uplink.drain():
            self.take(node, msg.key, msg.payload, plan.t)

    def take(self, node: ActorNode, key: str, payload: bytes, t: int) -> None:
        """One payload of round ``t`` reaches the Actor (sim.link_budget filters here)."""
        node.logic.receive(key, payload)

    def finish(self, node: ActorNode, t: int) -> None:
        """After the last round: the done plan to Sensors still within their T rounds."""
        if self.setup.nodes and t <= self.setup.params.T:
            node.publish_done(t)
            for sensor in self.setup.nodes:
                sensor.poll()


class Diagnosis:
    """Each round's plan against the true map (:func:`actor.diagnosis.diagnose_round`)."""

    def __init__(self, grid: GridMap, node: ActorNode) -> None:
        self.grid, self.node = grid, node
        self.rounds: list[RoundDiagnosis] = []
        self.misled: set[int] = set()
        self.hidden: set[int] = set()

    def __call__(self, t: int, plan: PlanMessage) -> None:
        actor, p = self.node.logic, self.node.params
        rd, bad, hid = diagnose_round(
            t, actor.path, actor.plan_values, self.grid.values, actor.sensor_informed(),
            p.goal, a=p.a, eps=p.eps, connectivity=p.connectivity)
        self.rounds.append(rd)
        self.misled.update(bad.tolist())
        self.hidden.update(hid.tolist())

    def fields(self) -> dict:
        """The result's diagnosis fields."""
        return {"diagnosis": self.rounds,
                "misled_cells": np.array(sorted(self.misled), dtype=np.int64),
                "hidden_cells": np.array(sorted(self.hidden), dtype=np.int64)}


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
    node, exchange = setup.node, InProcessExchange(setup)
    diagnosis = Diagnosis(grid, node) if diagnose else None
    node.observe_here()
    t = run_rounds(node, exchange, record=record, on_plan=diagnosis)
    exchange.finish(node, t)
    setup.close()
    # where each Sensor sensed, one cell per payload: what the Actor of the distributed
    # runtime knows from the payload headers (the move after the last one is not seen)
    sensors = {n.logic.sensor_id: ([st.position for st in n.steps] or [n.body.trajectory[0]],
                                   [st.theta for st in n.steps]) for n in setup.nodes}
    return node.result(method.name, t, record=record, sensors=sensors,
                       **(diagnosis.fields() if diagnosis else {}))

"""The round driver: one loop of lockstep rounds for every runner of the Actor.

Round ``t`` (docs/runtime.md, "Protocol"): the Actor plans pi*_t (Eq. (path)) and, with
central selection, every u^s_t (Algorithm 1) for the round's active Sensors; the plan goes
out and the round's payloads come in; the round closes (C^A_t grows, Eq. (decod_paper));
the Actor moves one cell along pi*_t and observes. Until the goal or ``max_actor_steps``.

:func:`run_rounds` is that loop, once. What differs between runners is only how a round's
plan goes out and its payloads come in, an :class:`Exchange`: in memory with the Sensors
polled in turn (:mod:`sim.episode`, :mod:`sim.link_budget`, :mod:`bench.scale`), over a
bus with membership and a deadline (:mod:`actor.runtime`), from the payload log after a
restart (:mod:`actor.replay`), or none at all (Uninformed, :mod:`actor.baseline`).
:class:`ActorNode` binds the node logic to a bus and the Actor's own view, as
:class:`sensor.node.SensorNode` does for a Sensor, and assembles the result.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from typing import Any

from actor.node import ActorLogic, Verdict
from actor.planner import path_cost
from actor.result import EpisodeResult, RoundRecord
from common.codebook import Codebook, default_codebook
from common.codec import PayloadFormat
from common.grid import Cell, GridMap
from common.messages import PLAN_KEY, PlanMessage
from common.methods import Method
from common.params import Params
from common.transport.bus import Bus
from common.world import World

#: Zenoh-level bytes of one message on a key (``framing(key, payload_bytes)``), if known.
Framing = Callable[[str, int], int]


class ActorNode:
    """:class:`ActorLogic` bound to a bus (may be None: no Sensors) and its own view of the
    world; keeps the round records, the downlink counts and what each Sensor's accepted
    payloads said (their cells and templates, the Actor's view)."""

    def __init__(self, logic: ActorLogic, world: World, bus: Bus | None = None, *,
                 framing: Framing | None = None) -> None:
        self.logic = logic
        self.world = world
        self.bus = bus
        self.framing = framing
        self.sensor_ids = list(logic.sensor_starts)
        self.rounds: list[RoundRecord] = []
        self.downlink = [0, 0, 0]  # payload bytes, framing bytes, messages (one per receiver)
        self.trajectories: dict[int, list[Cell]] = {s: [] for s in self.sensor_ids}
        self.thetas: dict[int, list[int]] = {s: [] for s in self.sensor_ids}
        self.plan_s = self.close_s = 0.0  # the last round's compute, wall seconds

    @classmethod
    def build(cls, grid: GridMap, params: Params, method: Method,
              sensor_starts: Mapping[int, Cell], bus: Bus | None = None, *,
              codebook: Codebook | None = None, framing: Framing | None = None) -> ActorNode:
        """The Actor of one episode or mission of ``method`` (every runner builds it here)."""
        params = params.replace(transmit_variance=method.transmit_variance)
        logic = ActorLogic(
            params=params, codebook=codebook or default_codebook(),
            fmt=PayloadFormat.from_params(params), map_shape=grid.shape,
            selection=method.selection, sensor_starts=dict(sensor_starts),
        )
        world = World(grid, actor_view=params.actor_view, sensor_view=params.sensor_view,
                      sensor_speed=params.sensor_speed)
        return cls(logic, world, bus, framing=framing)

    @property
    def params(self) -> Params:
        return self.logic.params

    def plan(self, t: int, active: list[int]) -> PlanMessage:
        started = time.perf_counter()
        plan = self.logic.plan(t, active)
        self.plan_s = time.perf_counter() - started
        return plan

    def publish_plan(self, plan: PlanMessage, receivers: int) -> None:
        """Send the round's plan on ``p``, counted once per receiving Sensor."""
        data = plan.encode()
        assert self.bus is not None, "an Actor without a bus has no Sensors to plan for"
        self.bus.publish(PLAN_KEY, data)
        self.count_downlink(data, receivers)

    def count_downlink(self, data: bytes, receivers: int) -> None:
        self.downlink[0] += len(data) * receivers
        self.downlink[2] += receivers
        if self.framing is not None:
            self.downlink[1] += self.framing(PLAN_KEY, len(data)) * receivers

    def publish_done(self, t: int) -> None:
        """The done plan: the mission is over for every Sensor (not counted as downlink)."""
        assert self.bus is not None
        self.bus.publish(PLAN_KEY, PlanMessage(t=t, path=(), actions={}, done=True).encode())

    def close_round(self) -> None:
        """Keep each accepted payload's cell and template, then close the round (C^A_t)."""
        started = time.perf_counter()
        for sid, (msg, _ab) in sorted(self.logic.pending.items()):
            self.thetas.setdefault(sid, []).append(int(msg.theta))
            self.trajectories.setdefault(sid, []).append(tuple(msg.position))
        self.logic.close_round()
        self.close_s = time.perf_counter() - started

    def observe_here(self) -> None:
        """The Actor's own exact view at its position (alpha_j x = o_j)."""
        self.logic.observe(*self.world.actor_observation(self.logic.position))

    def move(self) -> None:
        """One cell along pi*_t, then the view from there."""
        self.logic.observe(*self.world.actor_observation(self.logic.advance()))

    def result(self, method_name: str, steps: int, *, record: bool,
               sensors: Mapping[int, tuple[list[Cell], list[int]]] | None = None,
               **extra: Any) -> EpisodeResult:
        """The run as an :class:`EpisodeResult`: cost C (sum of c_eps over the cells
        occupied, on the true map), bits, bytes; the estimate and h_t when ``record``.

        ``sensors`` (the in-process simulator, which knows its Sensors): each one's cells
        and templates as sent; otherwise as accepted (a Sensor that sent nothing: its
        start). ``extra`` goes into the result as it is (diagnosis)."""
        logic, p = self.logic, self.params
        stats = logic.stats
        if sensors is None:
            sensors = {s: (list(self.trajectories[s]) or [logic.sensor_starts[s]],
                           list(self.thetas[s])) for s in self.sensor_ids}
        return EpisodeResult(
            method=method_name, goal=p.goal, reached_goal=logic.at_goal,
            cost=path_cost(self.world.grid.values, logic.trajectory, a=p.a, eps=p.eps),
            steps=steps, actor_path=list(logic.trajectory),
            bits_per_sensor={s: int(stats.body_bits[s]) for s in self.sensor_ids},
            sensor_trajectories={s: tr for s, (tr, _) in sensors.items()},
            sensor_starts=dict(logic.sensor_starts),
            thetas={s: th for s, (_, th) in sensors.items()},
            uplink_bytes=int(sum(stats.payload_bytes.values())),
            downlink_bytes=self.downlink[0],
            rejected=sum(v for k, v in stats.verdicts.items() if k is not Verdict.ACCEPTED),
            rounds=self.rounds,
            estimate=logic.estimate() if record else None,
            uncertainty=logic.uncertainty() if record else None,
            **extra,
        )


class Exchange:
    """How a round's plan goes out and its payloads come in; this base has no Sensors.

    The driver calls, per round: :meth:`active`, then (after planning) :meth:`exchange`,
    then, after the move, :meth:`after_round`; :meth:`stopped` before each round.
    """

    def active(self, t: int) -> list[int]:
        """The Sensors of round ``t`` (their ids, ascending)."""
        return []

    def sensor_positions(self, node: ActorNode) -> dict[int, Cell]:
        """Where the Sensors are at the round's start, for its :class:`RoundRecord`."""
        return dict(node.logic.sensor_positions)

    def exchange(self, node: ActorNode, plan: PlanMessage, active: list[int]) -> None:
        """Send ``plan`` to ``active`` and hand their payloads to ``node.logic.receive``."""

    def after_round(self, node: ActorNode, t: int, active: list[int]) -> None:
        """Round ``t`` is closed and the Actor has moved."""

    def stopped(self, t: int) -> bool:
        """True to end the rounds before round ``t``."""
        return False


def run_rounds(node: ActorNode, exchange: Exchange, *, t: int = 0, record: bool = True,
               on_plan: Callable[[int, PlanMessage], None] | None = None) -> int:
    """Run rounds ``t, t + 1, ...`` until the goal, ``max_actor_steps`` or ``stopped``;
    returns the next round's index (the Actor's steps). ``record`` keeps a
    :class:`RoundRecord` per round; ``on_plan(t, plan)`` sees each plan (diagnosis)."""
    logic, p = node.logic, node.params
    while not logic.at_goal and t < p.max_actor_steps and not exchange.stopped(t):
        active = exchange.active(t)
        if record:
            node.rounds.append(RoundRecord(t, logic.position, (),
                                           exchange.sensor_positions(node)))
        plan = node.plan(t, active)
        if record:
            node.rounds[-1].path = plan.path
        if on_plan is not None:
            on_plan(t, plan)
        exchange.exchange(node, plan, active)
        if active:
            node.close_round()
        node.move()
        exchange.after_round(node, t, active)
        t += 1
    return t

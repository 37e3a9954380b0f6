"""The rounds of ``tde bench scale``, timed: :func:`actor.rounds.run_rounds` in memory with
the Actor's compute (plan, close_round) and Sensor 1's poll measured per round (wall s)."""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from typing import Any

from actor.rounds import ActorNode, run_rounds
from common.codebook import default_codebook
from common.grid import Cell, GridMap
from common.messages import PlanMessage
from common.methods import Method
from common.params import Params
from sim.episode import EpisodeSetup, InProcessExchange, episode_setup


class TimedExchange(InProcessExchange):
    """The in-memory round, stopping after ``rounds``; keeps each round's Actor seconds
    (plan + close_round) and Sensor 1's (its poll: sense, encode, publish, move)."""

    def __init__(self, es: EpisodeSetup, rounds: int, progress: str = "") -> None:
        super().__init__(es)
        self.rounds, self.progress = rounds, progress
        self.actor_s: list[float] = []
        self.sensor_s: list[float] = []
        self.sensor_dt = 0.0

    def stopped(self, t: int) -> bool:
        return t >= self.rounds

    def exchange(self, node: ActorNode, plan: PlanMessage, active: list[int]) -> None:
        self.sensor_dt = 0.0
        if not active:
            return
        node.publish_plan(plan, len(active))
        for sensor in self.setup.nodes:
            t0 = time.perf_counter()
            sensor.poll()
            if sensor.logic.sensor_id == 1:
                self.sensor_dt = time.perf_counter() - t0
        for msg in self.setup.uplink.drain():
            node.logic.receive(msg.key, msg.payload)

    def after_round(self, node: ActorNode, t: int, active: list[int]) -> None:
        dt_actor = node.plan_s + (node.close_s if active else 0.0)
        self.actor_s.append(dt_actor)
        self.sensor_s.append(self.sensor_dt)
        if self.progress:
            print(f"{self.progress} round {t}: Actor {dt_actor:.3f} s, Sensor 1 "
                  f"{self.sensor_dt:.3f} s", file=sys.stderr, flush=True)


def run_timed(grid: GridMap, params: Params, meth: Method, sensor_starts: Sequence[Cell],
              rounds: int, *, progress: str = "") -> tuple[list[float], list[float], Any]:
    """(Actor seconds per round, Sensor 1's seconds per round, the Actor's node logic)."""
    es = episode_setup(grid, params, meth, list(sensor_starts), default_codebook())
    timed = TimedExchange(es, rounds, progress)
    es.node.observe_here()
    try:
        run_rounds(es.node, timed, record=False)
    finally:
        es.close()
    return timed.actor_s, timed.sensor_s, es.actor

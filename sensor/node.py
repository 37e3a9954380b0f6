"""A Sensor's per-round behaviour (node logic), the same in the simulator and the Zenoh peer.

Each round (:meth:`SensorLogic.step`) the Sensor senses, turns the Actor's path into the
weights W_t (Eq. (path_weights), the "Path Converter"), encodes (Eq. (encoder)), keeps what
it sent in its own ``C^s_t`` and picks its next cell; an action moves ``sensor_speed``
cells, and one that would leave the valid area is a STAY
(:func:`common.action_selector.apply_sensor_move`, the rule the Actor predicts with).
:class:`SensorLogic` holds no transport; :class:`SensorNode` binds it to a
:class:`~common.transport.bus.Bus` and a body.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from common.action_selector import SensorAction, apply_sensor_move, select_sensor_actions
from common.codebook import Codebook
from common.codec import PayloadFormat
from common.errors import TdeError
from common.grid import Cell
from common.messages import PLAN_KEY, MessageError, PlanMessage, sensor_key
from common.methods import Method, SensorPolicy, square_route
from common.params import Params
from common.transport.bus import Bus
from common.weights import path_weights, task_driven_reward
from sensor.encoder import Encoder

log = logging.getLogger(__name__)



@dataclass(frozen=True)
class SensorStep:
    """What one round produced: the payload sent, its theta and body bits, the next cell."""

    t: int
    position: Cell
    theta: int
    payload: bytes
    body_bits: int
    target: Cell


class SensorLogic:
    """Transport-free node logic of Sensor ``sensor_id``."""

    def __init__(
        self,
        *,
        sensor_id: int,
        params: Params,
        codebook: Codebook,
        fmt: PayloadFormat,
        map_shape: tuple[int, int],
        policy: SensorPolicy | str = SensorPolicy.CENTRAL,
        route: Sequence[Cell] = (),
        thetas: tuple[int, ...] | None = None,
    ) -> None:
        if policy not in tuple(SensorPolicy):
            raise ValueError(f"unknown Sensor policy {policy!r} "
                             f"(one of {', '.join(SensorPolicy)})")
        policy = SensorPolicy(policy)
        if policy is SensorPolicy.PREDEFINED and not route:
            raise ValueError("a predefined-path Sensor needs a route")
        if codebook.window != (params.sensor_view, params.sensor_view):
            raise ValueError(f"codebook window {codebook.window} does not match the Sensor view "
                             f"{params.sensor_view}x{params.sensor_view}")
        self.sensor_id = sensor_id
        self.params = params
        self.map_shape = map_shape
        self.policy = policy
        self.route = tuple(route)
        self.encoder = Encoder(
            sensor_id=sensor_id, params=params, codebook=codebook, fmt=fmt,
            map_shape=map_shape, thetas=thetas, prune=params.encoder_prune,
        )
        self.view = params.sensor_view
        self.last_round = -1

    @classmethod
    def for_method(cls, method: Method, sensor_id: int, start: Cell, params: Params,
                   codebook: Codebook, map_shape: tuple[int, int], *,
                   thetas: tuple[int, ...] | None = None) -> SensorLogic:
        """Sensor ``sensor_id`` at ``start`` as ``method`` drives it (every runner builds its
        Sensors here): its policy, the AS/FI square route from ``start``, and the templates
        ``thetas`` (default: the method's)."""
        route = (
            square_route(start, params.T, map_shape, codebook.window[0], method.direction,
                         speed=params.sensor_speed)
            if method.sensor_policy is SensorPolicy.PREDEFINED else ()
        )
        return cls(
            sensor_id=sensor_id, params=params, codebook=codebook,
            fmt=PayloadFormat.from_params(params), map_shape=map_shape,
            policy=method.sensor_policy, route=route,
            thetas=method.thetas if thetas is None else thetas,
        )

    def step(self, plan: PlanMessage, position: Cell, window_values: np.ndarray) -> SensorStep:
        """One round at ``position`` (the body's real position) given the plan of round t.

        At ``p^s_t`` (where the body really is: the simulated world, or the vehicle's
        telemetry) the Sensor records its window (x~), turns the plan's pi*_t into W_t, runs
        the encoder and adds the chosen abstraction to its own C^s_t; its next cell is the
        Actor's action (central selection, Scenario 1), its own value iteration on its own
        uncertainty (single Sensor, Scenario 2), or the next cell of a predefined route (AS
        and FI). Publishing the payload is :class:`SensorNode`'s.
        """
        enc = self.encoder
        enc.observe(position, window_values)
        weights = path_weights(plan.path, self.map_shape, v=self.params.v)
        choice = enc.choose(position, window_values, weights, plan.t)
        enc.commit(choice.abstraction)
        self.last_round = plan.t
        target = self._next_cell(plan, position, weights)
        return SensorStep(
            t=plan.t, position=position, theta=choice.theta, payload=choice.payload,
            body_bits=choice.body_bits, target=target,
        )

    def _next_cell(self, plan: PlanMessage, position: Cell, weights: np.ndarray) -> Cell:
        speed = self.params.sensor_speed
        if self.policy is SensorPolicy.PREDEFINED:
            # the route's cell of round t + 1 (sensor_speed cells of the square further on);
            # after skipped rounds (a lost plan, a late join) it is further away: sensor_speed
            # cells towards it, along the row first
            goal = self.route[min(plan.t + 1, len(self.route) - 1)]
            dr, dc = goal[0] - position[0], goal[1] - position[1]
            if abs(dr) + abs(dc) <= speed:
                return goal
            mr = int(np.sign(dr)) * min(abs(dr), speed)
            mc = int(np.sign(dc)) * min(abs(dc), speed - abs(mr))
            return (position[0] + mr, position[1] + mc)
        if self.policy is SensorPolicy.CENTRAL:
            code = plan.actions.get(self.sensor_id, int(SensorAction.STAY))
            action = SensorAction(code) if code in SensorAction._value2member_map_ else None
            if action is None:
                log.warning("sensor %d: plan %d has unknown action %r; staying",
                            self.sensor_id, plan.t, code)
                action = SensorAction.STAY
        else:
            h = self.encoder.uncertainty().reshape(self.map_shape)
            R = task_driven_reward(weights.reshape(self.map_shape), h)
            p = self.params
            (action,) = select_sensor_actions(
                R, [position], ell=p.ell, gamma=p.gamma, tol=p.vi_tol, view=self.view,
                speed=speed,
            )
        return apply_sensor_move(position, action, self.map_shape, self.view, speed)


class SensorBody(Protocol):
    """The Sensor's body: where it really is, what it sees, how it moves.

    Failures are :class:`~common.world.BodyError` (a TdeError): the node counts them and goes on.
    """

    def position(self) -> Cell: ...
    def sense(self, position: Cell) -> np.ndarray: ...
    def move_to(self, target: Cell) -> None: ...


class SensorNode:
    """:class:`SensorLogic` bound to a bus and a body; counts what it rejects."""

    def __init__(self, logic: SensorLogic, bus: Bus, body: SensorBody, *, prefix: str = "") -> None:
        self.logic = logic
        self.bus = bus
        self.body = body
        self.key = sensor_key(logic.sensor_id, prefix)
        self.plans = bus.subscribe(prefix + PLAN_KEY, capacity=64)
        self.rejected = 0
        self.resent = 0
        self.stale = 0  # plans of a round already passed (late or repeated deliveries)
        self.steps: list[SensorStep] = []
        self.done = False

    def handle(self, data: bytes) -> SensorStep | None:
        """React to one plan message: sense, encode, publish, move. Bad input is counted."""
        try:
            plan = PlanMessage.decode(data)
        except MessageError as e:
            self.rejected += 1
            log.warning("sensor %d: rejected plan: %s", self.logic.sensor_id, e)
            return None
        if plan.done:
            self.done = True
            return None
        horizon = self.logic.params.T
        if plan.t > horizon:  # the Actor plans for Sensors at t = 0..T only
            self.rejected += 1
            log.warning("sensor %d: rejected plan %d: past the Sensors' horizon T = %d "
                        "(it would make every later plan stale)",
                        self.logic.sensor_id, plan.t, horizon)
            return None
        cells = self.logic.map_shape[0] * self.logic.map_shape[1]
        if len(plan.path) > cells:  # a shortest path visits a cell at most once
            self.rejected += 1
            log.warning("sensor %d: rejected plan %d: a path of %d cells on a map of %d",
                        self.logic.sensor_id, plan.t, len(plan.path), cells)
            return None
        if plan.t == self.logic.last_round and self.steps:
            # the same round again (an Actor restarted mid-round re-sends its plan): send
            # the same payload again, never a new one; the Actor drops duplicates
            self.bus.publish(self.key, self.steps[-1].payload)
            self.resent += 1
            return None
        if plan.t < self.logic.last_round:
            self.stale += 1
            return None
        try:
            position = self.body.position()
            step = self.logic.step(plan, position, self.body.sense(position))
        except TdeError as e:
            self.rejected += 1
            log.warning("sensor %d: round %d failed: %s", self.logic.sensor_id, plan.t, e)
            return None
        self.bus.publish(self.key, step.payload)
        self.steps.append(step)
        try:
            self.body.move_to(step.target)
        except TdeError as e:  # the body stays where it is; its next position says so
            self.rejected += 1
            log.warning("sensor %d: round %d: cannot move to %s: %s", self.logic.sensor_id,
                        plan.t, step.target, e)
        return step

    def poll(self, timeout: float | None = None) -> list[SensorStep]:
        """Handle every plan waiting in the inbox (waiting up to ``timeout`` for the first)."""
        out = []
        msg = self.plans.get(timeout)
        while msg is not None:
            step = self.handle(msg.payload)
            if step is not None:
                out.append(step)
            msg = self.plans.get(None)
        return out

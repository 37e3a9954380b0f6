"""The Actor's per-round behaviour (node logic), the same in the simulator and the Zenoh peer.

Round ``t`` (``docs/design.md``, "Rounds"): :meth:`ActorLogic.plan` decodes C^A_t
(Eq. (decod_paper)), plans pi*_t (Eq. (path)) and, with central selection, every active
Sensor's action u^s_t (Algorithm 1: Eq. (bounds), Eq. (path_weights), Eq. (reward));
:meth:`~ActorLogic.receive` judges each payload (accepted, malformed, stale, duplicate,
forged); :meth:`~ActorLogic.close_round` adds the accepted ones in sensor-id order, so
arrival order never matters; :meth:`~ActorLogic.advance` moves one cell along pi*_t. Each
Sensor's position is its header position of round t moved by the action u^s_t sent.
"""

from __future__ import annotations

import enum
import logging
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from actor.plan_values import MAJORITY_MODES, WallClaims, plan_values
from actor.planner import plan_path
from common.action_selector import apply_sensor_move, sensor_action_selector
from common.codebook import Codebook
from common.codec import CodecError, PayloadFormat, decode_message, to_abstraction
from common.decoding import IncrementalDecoder
from common.grid import Cell
from common.messages import PlanMessage, sensor_id_from_key
from common.methods import Selection
from common.params import Params
from common.uncertainty import free_share_bound

log = logging.getLogger(__name__)


class Verdict(enum.Enum):
    """What the Actor did with one uplink payload."""

    ACCEPTED = "accepted"
    MALFORMED = "malformed"
    STALE = "stale"
    DUPLICATE = "duplicate"
    FORGED = "forged"


@dataclass
class ActorStats:
    """Counters of uplink traffic, per verdict and per Sensor."""

    verdicts: Counter = field(default_factory=Counter)
    body_bits: Counter = field(default_factory=Counter)
    payload_bytes: Counter = field(default_factory=Counter)
    messages: Counter = field(default_factory=Counter)
    # Sensors whose round-0 payload came from another start than the mission's: their
    # reported start (both read the starts from the mission file, so they must agree)
    start_mismatches: dict[int, Cell] = field(default_factory=dict)


class ActorLogic:
    """Transport-free node logic of the Actor."""

    def __init__(
        self,
        *,
        params: Params,
        codebook: Codebook,
        fmt: PayloadFormat,
        map_shape: tuple[int, int],
        selection: Selection | str | None,
        sensor_starts: dict[int, Cell] | None = None,
    ) -> None:
        if selection is not None and selection not in tuple(Selection):
            raise ValueError(f"unknown selection {selection!r} "
                             f"(one of {', '.join(Selection)} or None)")
        selection = None if selection is None else Selection(selection)
        self.params = params
        self.codebook = codebook
        self.fmt = fmt
        self.map_shape = map_shape
        self.selection = selection
        n = map_shape[0] * map_shape[1]
        self.decoder = IncrementalDecoder(n)
        # cells some accepted abstraction covers (for diagnosis: actor.diagnosis)
        self.covered = np.zeros(n, dtype=bool)
        # the values the last plan priced (Eq. (cell_cost) of them): xhat, or plan_on's
        self.plan_values: np.ndarray | None = None
        self.wall_claims = WallClaims(n)  # plan_on = "checked" (actor.plan_values)
        # the majority modes (actor.plan_values): per cell the least free-share bound of the
        # abstractions added so far (common.uncertainty.free_share_bound), how many taken in
        self._free_share = np.ones(n)
        self._free_share_taken = 0
        self.position: Cell = params.start
        self.trajectory: list[Cell] = [params.start]
        self.sensor_positions: dict[int, Cell] = dict(sensor_starts or {})
        self.sensor_starts: dict[int, Cell] = dict(sensor_starts or {})
        # the mission's Sensors (None: accept any id, e.g. when Sensors join unannounced)
        self.known: set[int] | None = set(sensor_starts) if sensor_starts is not None else None
        self.actions: dict[int, int] = {}
        self.round = 0
        self.path: tuple[Cell, ...] = ()
        self.pending: dict[int, tuple] = {}
        self.seen: set[tuple[int, int]] = set()
        self.stats = ActorStats()

    # -- sensing and planning --------------------------------------------------
    def observe(self, cells: np.ndarray, values: np.ndarray) -> None:
        """Record the Actor's own exact observations (alpha_j x = o_j)."""
        if self.params.plan_on == "checked":
            self.wall_claims.check(cells, values, np.isnan(self.decoder.exact),
                                   eps=self.params.eps)
        self.decoder.observe_exact(cells, values)

    @property
    def observed_blocked(self) -> np.ndarray:
        """Cells the Actor saw itself with ``x > eps`` (actor.planner.plan_path)."""
        return (self.decoder.exact > self.params.eps).reshape(self.map_shape)  # NaN: False

    def sensor_informed(self) -> np.ndarray:
        """``(H, W)`` bool: cells a received abstraction covers that the Actor has not seen."""
        return (self.covered & np.isnan(self.decoder.exact)).reshape(self.map_shape)

    def free_share(self) -> np.ndarray:
        """``(H, W)``: per cell the least bound on the traversable share of a compressed
        cell containing it (:func:`common.uncertainty.free_share_bound`; 1 where none
        does). A payload sent without the variance has no spread to test its means by:
        where its mean is above ``eps`` the bound is taken as 0 (the claim stands, as with
        ``warn``), except with ``plan_on = "majority-strict"``, which keeps the box's bound
        (:func:`common.uncertainty.free_share_bound`). Updated with the abstractions added
        since the last call."""
        new = self.decoder.added_since(self._free_share_taken)
        for ab in new:
            cells, q = free_share_bound(ab, self.params.eps)
            if ab.variance is None and self.params.plan_on != "majority-strict":
                q = np.where(q < 1.0, 0.0, q)  # no spread sent to test the claim by: it stands
            np.minimum.at(self._free_share, cells, q)
        self._free_share_taken += len(new)
        return self._free_share.reshape(self.map_shape)

    def estimate(self) -> np.ndarray:
        """xhat*_t on the map grid, Eq. (decod_paper) over C^A_t."""
        return self.decoder.decode().xhat.reshape(self.map_shape)

    def uncertainty(self) -> np.ndarray:
        """h_t on the map grid, Eq. (bounds) over C^A_t."""
        return self.decoder.uncertainty_bound().reshape(self.map_shape)

    def plan(self, t: int, active: list[int]) -> PlanMessage:
        """pi*_t from the current estimate and, with central selection, every u^s_t."""
        p = self.params
        self.round = t
        xhat = self.estimate()
        if p.plan_on != "decode":
            lower, upper = (b.reshape(self.map_shape) for b in self.decoder.uncertainty_interval())
            seen = ~np.isnan(self.decoder.exact).reshape(self.map_shape)
            sensed = self.sensor_informed()
            share = self.free_share() if p.plan_on in MAJORITY_MODES else None
            values = plan_values(p.plan_on, xhat, lower, upper, eps=p.eps, sensed=sensed,
                                 seen=seen, free_share=share)
            if p.plan_on == "checked":
                values = self.wall_claims.values(values, xhat, lower, sensed, eps=p.eps)
            xhat = values
        self.plan_values = xhat
        observed = self.observed_blocked if p.avoid_observed_obstacles else None
        result = plan_path(xhat, self.position, p.goal, a=p.a, eps=p.eps,
                           connectivity=p.connectivity, observed_blocked=observed)
        self.path = result.path or (self.position,)
        self.actions = {}
        ids = sorted(s for s in active if s in self.sensor_positions)
        if self.selection is not None and ids:
            h = self.uncertainty()
            chosen = sensor_action_selector(
                h, self.path, [self.sensor_positions[s] for s in ids], p,
                greedy=self.selection is Selection.GREEDY,
            )
            self.actions = {s: int(a) for s, a in zip(ids, chosen, strict=True)}
        for s in ids:
            self.sensor_positions[s] = self._moved(self.sensor_positions[s], s)
        return PlanMessage(t=t, path=self.path, actions=dict(self.actions))

    def _moved(self, cell: Cell, sensor: int) -> Cell:
        """Where Sensor ``sensor`` at ``cell`` goes with this round's action: the Sensor's
        own rule (``sensor_speed`` cells, STAY where the view would not fit)."""
        p = self.params
        return apply_sensor_move(cell, self.actions.get(sensor, 0), self.map_shape,
                                 p.sensor_view, p.sensor_speed)

    # -- uplink ----------------------------------------------------------------
    def receive(self, key: str, payload: bytes) -> Verdict:
        """Check one Sensor payload of the current round and hold it if acceptable."""
        verdict = self._judge(key, payload)
        self.stats.verdicts[verdict] += 1
        if verdict is not Verdict.ACCEPTED:
            log.info("actor: %s payload on %r (%d bytes)", verdict.value, key, len(payload))
        return verdict

    def _judge(self, key: str, payload: bytes) -> Verdict:
        sender = sensor_id_from_key(key)
        try:
            msg = decode_message(payload, self.codebook, self.fmt, self.map_shape)
        except CodecError as e:
            log.warning("actor: malformed payload from %r: %s", key, e)
            return Verdict.MALFORMED
        if sender is None or msg.sensor_id != sender:
            return Verdict.FORGED
        if self.known is not None and sender not in self.known:
            return Verdict.FORGED  # a Sensor id that is not part of the mission
        if (msg.sensor_id, msg.t) in self.seen:
            return Verdict.DUPLICATE
        if msg.t != self.round:
            return Verdict.STALE
        self.seen.add((msg.sensor_id, msg.t))
        ab = to_abstraction(msg, self.codebook, self.fmt, self.map_shape)
        self.pending[msg.sensor_id] = (msg, ab)
        self.stats.body_bits[msg.sensor_id] += self.fmt.body_bits(ab.k)
        self.stats.payload_bytes[msg.sensor_id] += len(payload)
        self.stats.messages[msg.sensor_id] += 1
        self._check_start(msg.sensor_id, msg.t, msg.position)
        self.sensor_positions[msg.sensor_id] = self._moved(msg.position, msg.sensor_id)
        return Verdict.ACCEPTED

    def _check_start(self, sid: int, t: int, position: Cell) -> None:
        """Round 0 is sent from the Sensor's start, which the Actor read from the same
        mission: a different one means the two processes read different missions (or a
        vehicle that is not where the mission put it). The payload is still used, at the
        position its header gives."""
        expected = self.sensor_starts.get(sid)
        if t == 0 and expected is not None and tuple(position) != tuple(expected):
            self.stats.start_mismatches[sid] = tuple(position)
            log.warning("actor: Sensor %d starts at %s, but the mission puts it at %s: do "
                        "all processes read the same mission file (and --seed)?",
                        sid, tuple(position), tuple(expected))

    def close_round(self) -> list[int]:
        """Add this round's accepted payloads to C^A_t, in sensor-id order; returns the ids."""
        ids = sorted(self.pending)
        for s in ids:
            ab = self.pending[s][1]
            self.decoder.add(ab)
            self.covered[ab.cells] = True
        self.pending.clear()
        return ids

    # -- moving ----------------------------------------------------------------
    @property
    def at_goal(self) -> bool:
        return self.position == self.params.goal

    def advance(self) -> Cell:
        """Move one cell along pi*_t (stay when already at the goal or without a path)."""
        if not self.at_goal and len(self.path) > 1:
            self.position = self.path[1]
        self.trajectory.append(self.position)
        return self.position

"""What an episode produced: :class:`RoundRecord` per round and the :class:`EpisodeResult`.

The same records for the in-process simulator (:func:`sim.episode.run_episode`) and the
Actor's runtime, assembled in one place (:meth:`actor.rounds.ActorNode.result`): ``tde
sim`` and ``tde actor`` report one shape, and the figures draw either.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from actor.diagnosis import RoundDiagnosis, episode_diagnosis, templates_sent
from common.codebook import Codebook
from common.grid import Cell


@dataclass
class RoundRecord:
    """What a figure needs of one round: positions and the Actor's predicted path."""

    t: int
    actor: Cell
    path: tuple[Cell, ...]
    sensors: dict[int, Cell]


@dataclass
class EpisodeResult:
    """Outcome and metrics of one episode (bits are the codec's exact body bits)."""

    method: str
    goal: Cell
    reached_goal: bool
    cost: float
    steps: int
    actor_path: list[Cell]
    bits_per_sensor: dict[int, int]
    sensor_trajectories: dict[int, list[Cell]]  # the cell of each payload sent, in order
    sensor_starts: dict[int, Cell]
    thetas: dict[int, list[int]]
    uplink_bytes: int
    downlink_bytes: int
    rejected: int
    rounds: list[RoundRecord] = field(default_factory=list, repr=False)
    estimate: np.ndarray | None = field(default=None, repr=False)
    uncertainty: np.ndarray | None = field(default=None, repr=False)
    # with diagnose=True: actor.diagnosis per round, and the flat cells that misled it
    diagnosis: list[RoundDiagnosis] = field(default_factory=list, repr=False)
    misled_cells: np.ndarray | None = field(default=None, repr=False)
    hidden_cells: np.ndarray | None = field(default=None, repr=False)

    def diagnosis_summary(self, uninformed: tuple[float, int] | None = None,
                          codebook: Codebook | None = None) -> dict:
        """The summary JSON's ``diagnosis`` (actor.diagnosis.episode_diagnosis)."""
        ks = ({i: t.k for i, t in enumerate(codebook.templates, start=1)}
              if codebook is not None else None)
        return episode_diagnosis(
            self.diagnosis, templates_sent(self.thetas, self.sensor_trajectories),
            cost=self.cost, steps=self.steps, uninformed=uninformed, codebook_k=ks)

    @property
    def bits_total(self) -> int:
        return int(sum(self.bits_per_sensor.values()))

    def summary(self) -> dict:
        return {
            "method": self.method,
            "reached_goal": self.reached_goal,
            "cost": self.cost,
            "steps": self.steps,
            "path_length": len(self.actor_path),
            "bits_total": self.bits_total,
            "bits_per_sensor": {str(k): v for k, v in sorted(self.bits_per_sensor.items())},
            "uplink_bytes": self.uplink_bytes,
            "downlink_bytes": self.downlink_bytes,
            "rejected": self.rejected,
            "sensor_starts": {str(k): list(v) for k, v in sorted(self.sensor_starts.items())},
            "actor_path": [list(c) for c in self.actor_path],
        }

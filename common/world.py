"""The simulated world: the ground-truth map gives each robot its local view.

Shared by the in-process simulator (:mod:`sim.episode`) and the distributed runtime, whose
Actor simulates its own view and whose Sensors may fly a simulated body on the mission
map; :func:`episode_starts` draws where the Sensors of episode ``i`` start.

The Actor sees the 5 x 5 window around it exactly (clipped at the map edge);
a Sensor sees its 7 x 7 window (Sensors stay where that window fits on the
map). The Actor moves one cell per time step, a Sensor at most ``sensor_speed``
cells (``Params.sensor_speed``, 1 in the paper: a Sensor action moves that many
cells in a straight line, a predefined route that many cells of its path);
Sensors fly over obstacles.
"""

from __future__ import annotations

import numpy as np

from common.errors import TdeError
from common.grid import Cell, GridMap, window_fits, window_indices
from common.methods import draw_sensor_starts
from common.params import Params


class BodyError(TdeError, ValueError):
    """The body cannot sense or move as asked (e.g. its view does not fit where it is)."""


def episode_starts(seed: int, i: int, n: int, grid: GridMap, params: Params) -> list[Cell]:
    """Sensor starts of episode ``i`` (independent of workers and order), within
    ``params.sensor_start_radius`` of the Actor's start: every method sees the same starts,
    whatever the number of workers or the order in which episodes finish."""
    rng = np.random.default_rng([seed, i])
    return draw_sensor_starts(rng, n, grid.shape, params.sensor_view, params.start,
                              radius=params.sensor_start_radius)


class World:
    """Ground truth for one episode."""

    def __init__(self, grid: GridMap, *, actor_view: int, sensor_view: int,
                 sensor_speed: int = 1) -> None:
        self.grid = grid
        self.actor_view = actor_view
        self.sensor_view = sensor_view
        self.sensor_speed = sensor_speed

    def actor_observation(self, cell: Cell) -> tuple[np.ndarray, np.ndarray]:
        """Flat indices and exact values of the Actor's view at ``cell`` (off-map cells dropped)."""
        idx = window_indices(cell, (self.actor_view, self.actor_view), self.grid.shape)
        idx = idx[idx >= 0]
        return idx, self.grid.flat[idx]

    def sensor_window(self, cell: Cell) -> np.ndarray:
        """The Sensor's full view at ``cell``, window-local row-major."""
        size = (self.sensor_view, self.sensor_view)
        if not window_fits(cell, size, self.grid.shape):
            raise BodyError(f"Sensor view at {cell} does not fit on the map")
        return self.grid.flat[window_indices(cell, size, self.grid.shape)]


class SimulatedSensorBody:
    """A Sensor body that moves exactly where it is told (direct kinematics)."""

    def __init__(self, world: World, start: Cell) -> None:
        self.world = world
        self.cell = start
        self.trajectory = [start]

    def position(self) -> Cell:
        return self.cell

    def sense(self, position: Cell) -> np.ndarray:
        return self.world.sensor_window(position)

    def move_to(self, target: Cell) -> None:
        """Go to ``target``, at most ``sensor_speed`` cells away (Manhattan: the cells of a
        4-connected path, so a straight Sensor move or a route's turn at a corner)."""
        dr, dc = target[0] - self.cell[0], target[1] - self.cell[1]
        if abs(dr) + abs(dc) > self.world.sensor_speed:
            raise BodyError(f"Sensor asked to jump from {self.cell} to {target} (more than "
                            f"sensor_speed = {self.world.sensor_speed} cells)")
        self.cell = target
        self.trajectory.append(target)

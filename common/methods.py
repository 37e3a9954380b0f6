"""The methods compared in the paper's experiments, and the choices the paper leaves open.

=================  =========  ============  =========  ==================================
method             Sensors    actions       variance   templates
=================  =========  ============  =========  ==================================
``uninformed``     none       -             -          -          (gives C_max)
``tde``            any        Actor, MDP l  sent       all 10     (Scenario 1, l = 1, 2, 10)
``greedy``         any        Actor, greedy sent       all 10
``tde-single``     1          own MDP, l=1  not sent   all 10     (Scenario 2)
``as``             1          square path   not sent   all 10     (psomiadis2023, AS)
``fi``             1          square path   not sent   theta = 1  (psomiadis2023, FI)
=================  =========  ============  =========  ==================================

Predefined square (AS, FI): the Sensor's start cell is the square's top-left
corner; the side is ``SQUARE_SIDE = 15`` cells so one lap is 4 * 15 = 60 = T
steps; clockwise goes right first, counter-clockwise goes down first. When the
square would leave the valid Sensor area it is shifted inside. Results of the
two directions are averaged (see :mod:`sim.experiments`). A Sensor of speed
``s`` (``Params.sensor_speed``) keeps the square and advances ``s`` cells of it
per round (a lap then takes ``60 / s`` rounds; a round that passes a corner
turns there, so that move is an L of ``s`` cells, not one straight Sensor action).

Sensor starts are drawn uniformly from the valid Sensor cells (7 x 7 view on
the map) within Chebyshev distance ``Params.sensor_start_radius`` (default
``SENSOR_START_RADIUS = 16``) of the Actor's start (the starts of the paper's
fig:simulations lie within 16 of (6, 29)).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from common.grid import Cell, MapError

SQUARE_SIDE = 15
SENSOR_START_RADIUS = 16


class Selection(enum.StrEnum):
    """How the Actor selects the Sensors' actions (Algorithm 1): value iteration on the
    MDP, or the greedy rule (the highest immediate reward)."""

    MDP = "mdp"
    GREEDY = "greedy"


class SensorPolicy(enum.StrEnum):
    """Where a Sensor's next move comes from: the Actor's plan message (``central``), its
    own single-Sensor MDP (``own``), or a predefined route (``predefined``, AS and FI)."""

    CENTRAL = "central"
    OWN = "own"
    PREDEFINED = "predefined"


@dataclass(frozen=True)
class Method:
    """How the Sensors are driven and what they send."""

    name: str
    selection: Selection | None  # Actor-side selection; None: the Actor selects nothing
    sensor_policy: SensorPolicy
    transmit_variance: bool = True
    thetas: tuple[int, ...] | None = None  # None: the whole codebook
    direction: str = ""  # predefined square: "cw" or "ccw"


def method(name: str, *, direction: str = "cw") -> Method:
    """The named method (see the module table)."""
    table = {
        "uninformed": Method("uninformed", None, SensorPolicy.CENTRAL),
        "tde": Method("tde", Selection.MDP, SensorPolicy.CENTRAL),
        "greedy": Method("greedy", Selection.GREEDY, SensorPolicy.CENTRAL),
        "tde-single": Method("tde-single", None, SensorPolicy.OWN, transmit_variance=False),
        "as": Method("as", None, SensorPolicy.PREDEFINED, transmit_variance=False,
                     direction=direction),
        "fi": Method("fi", None, SensorPolicy.PREDEFINED, transmit_variance=False,
                     thetas=(1,), direction=direction),
    }
    if name not in table:
        raise ValueError(f"unknown method {name!r} (one of {', '.join(table)})")
    return table[name]


METHOD_NAMES = ("uninformed", "tde", "greedy", "tde-single", "as", "fi")
#: The methods that fly exactly one Sensor (Scenario 2's).
SINGLE_SENSOR_METHODS = ("tde-single", "as", "fi")


def valid_sensor_cells(shape: tuple[int, int], view: int) -> np.ndarray:
    """All cells where a Sensor's view fits on the map, as an (n, 2) array, row-major."""
    r = view // 2
    if min(shape) < view:
        return np.zeros((0, 2), dtype=np.int64)
    rows, cols = np.mgrid[r:shape[0] - r, r:shape[1] - r]
    return np.stack([rows.ravel(), cols.ravel()], axis=1)


def draw_sensor_starts(
    rng: np.random.Generator, n: int, shape: tuple[int, int], view: int, near: Cell,
    radius: int = SENSOR_START_RADIUS,
) -> list[Cell]:
    """``n`` distinct Sensor start cells, uniform over valid cells within ``radius`` of ``near``."""
    cells = valid_sensor_cells(shape, view)
    if len(cells) < n:
        raise MapError(f"{n} Sensors need {n} distinct cells where a {view}x{view} view fits; "
                       f"a {shape[0]}x{shape[1]} map has {len(cells)}")
    if n == 0:
        return []
    close = cells[np.maximum(abs(cells[:, 0] - near[0]), abs(cells[:, 1] - near[1])) <= radius]
    if len(close) < n:
        close = cells
    pick = rng.choice(len(close), size=n, replace=False)
    return [(int(close[i, 0]), int(close[i, 1])) for i in pick]


def square_route(start: Cell, steps: int, shape: tuple[int, int], view: int,
                 direction: str, side: int = SQUARE_SIDE, *, speed: int = 1) -> list[Cell]:
    """The predefined square path as ``steps + 1`` cells (one per round), the first ``start``.

    The square's top-left corner is ``start`` shifted into the valid Sensor
    area so that the whole square fits; when it had to shift, the Sensor
    first flies to the corner by unit moves (rows first). ``speed`` cells of
    that unit path are covered per round: round ``t`` is its cell ``speed t``.
    """
    if direction not in ("cw", "ccw"):
        raise ValueError(f"square direction must be 'cw' or 'ccw', got {direction!r}")
    if not (isinstance(speed, int) and not isinstance(speed, bool) and speed >= 1):
        raise ValueError(f"Sensor speed must be an integer >= 1, got {speed!r}")
    r = view // 2
    side = max(1, min(side, shape[0] - 1 - 2 * r, shape[1] - 1 - 2 * r))
    top = min(max(start[0], r), shape[0] - 1 - r - side)
    left = min(max(start[1], r), shape[1] - 1 - r - side)
    moves = [(0, 1), (1, 0), (0, -1), (-1, 0)] if direction == "cw" else \
            [(1, 0), (0, 1), (-1, 0), (0, -1)]
    head = [start, *lead_in(start, (top, left))]  # unit path up to the corner (included)
    corners = [(top, left)]
    for dr, dc in moves[:3]:
        corners.append((corners[-1][0] + side * dr, corners[-1][1] + side * dc))

    def unit_cell(k: int) -> Cell:  # cell k of the unit path: the lead-in, then laps
        if k < len(head):
            return head[k]
        m = (k - len(head) + 1) % (4 * side)
        (r, c), (dr, dc) = corners[m // side], moves[m // side]
        return (r + (m % side) * dr, c + (m % side) * dc)

    return [unit_cell(speed * t) for t in range(steps + 1)]


def lead_in(start: Cell, target: Cell) -> list[Cell]:
    """Cells from ``start`` to ``target`` by unit moves (rows first), ``start`` excluded."""
    out, (r, c) = [], start
    while (r, c) != target:
        if r != target[0]:
            r += 1 if target[0] > r else -1
        else:
            c += 1 if target[1] > c else -1
        out.append((r, c))
    return out

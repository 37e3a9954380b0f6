"""Every parameter of the paper, with its default, in one frozen config type.

Section "Experiments" of the paper fixes: a = 0.025, eps = 0.501 (Eq. cell_cost),
v = 3.33 (Eq. path_weights), gamma = 0.9 (Eq. value_function), beta = 0.9 and
lambda(theta) = 0.05 k^theta (Eq. encoder), n_m = 24 and n_a = 4 (Eq. bit_abstr),
an Actor view of 5 x 5, a Sensor view of 7 x 7, T = 60 Sensor steps, start
(6, 29) and goal (43, 25) as ``(row, col)`` (see :mod:`common.grid`).

The remaining fields are choices the paper leaves open; each is documented on
its field. ``Params.from_mapping`` validates every field and names the field in
its error; ``load_params`` reads a TOML file (a ``[params]`` table or top level).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from common.errors import TdeError, is_int
from common.grid import Cell
from common.tomlfile import read_toml


class ConfigError(TdeError, ValueError):
    """A configuration value is invalid; the message names the file and the field."""


@dataclass(frozen=True, kw_only=True)
class Params:
    """Paper parameters (defaults from the paper's section "Experiments")."""

    # Eq. (cell_cost): movement penalty a and obstacle threshold eps.
    a: float = 0.025
    eps: float = 0.501
    # Eq. (path_weights): width v of the region of interest around pi*_t, in cells^2.
    v: float = 3.33
    # Eq. (value_function): discount factor.
    gamma: float = 0.9
    # Eq. (encoder): trade-off beta and lambda(theta) = lambda_per_cell * k^theta.
    beta: float = 0.9
    lambda_per_cell: float = 0.05
    # Eq. (bit_abstr): bits per compressed cell (mean + variance) and per template index.
    n_m: int = 24
    n_a: int = 4
    # Robots' views (odd side lengths, in cells).
    actor_view: int = 5
    sensor_view: int = 7
    # Number of Sensor steps T (the Sensors send at t = 0..T, i.e. T + 1 messages).
    T: int = 60
    # Actor start and goal, (row, col).
    start: Cell = (6, 29)
    goal: Cell = (43, 25)
    # MDP neighbourhood radius l (Chebyshev distance, in Sensor moves: l * sensor_speed cells).
    ell: int = 1
    # Cells a Sensor moves per round (each Sensor action moves this far); the paper's
    # robots traverse one cell per timestep. The Actor moves one cell a round, so this is
    # the Sensors' speed over the Actor's (docs/design.md, "Resolution").
    sensor_speed: int = 1
    # Sensor starts are drawn within this Chebyshev distance of the Actor's start, in
    # cells (common.methods.draw_sensor_starts; 16 holds the paper's fig:simulations starts).
    sensor_start_radius: int = 16
    # Actor action set: 4 (up, down, left, right) or 8 (plus diagonals).
    connectivity: int = 4
    # Value-iteration stopping tolerance on the sup-norm of the value update.
    vi_tol: float = 1e-6
    # Actor step cap: an episode that has not reached the goal by then is a failure.
    max_actor_steps: int = 1000
    # Transmit the variance V (False: the AS baseline / Scenario 2, n_m halved).
    transmit_variance: bool = True
    # Deviation from Eq. (cell_cost), on by default: the planner crosses a cell the Actor
    # has itself observed to be an obstacle only when no other route exists
    # (actor.planner, "Observed obstacles"). False gives the paper's planner exactly.
    avoid_observed_obstacles: bool = True
    # The encoder skips candidates its lower bound proves cannot win (sensor.encoder,
    # "Pruning"); the choice is the exhaustive search's. False decodes every candidate.
    encoder_prune: bool = True
    # Deviation, on by default: what the planner prices (actor.plan_values). "majority"
    # prices every cell Sensor data cover (and the Actor has not seen) at least at the
    # prior 0.5 (the data may warn of walls but never make ground look cheaper than
    # unknown ground), and keeps an unproven wall only where the mean and variance prove
    # most of its window blocked (Cantelli's inequality); "decode" is the paper's xhat
    # alone (with avoid_observed_obstacles, the planner of the committed Tables 1-2)
    # (docs/design.md, "Planning under compression uncertainty"; docs/results.md).
    plan_on: str = "majority"

    def __post_init__(self) -> None:
        _check(self)

    # -- derived -------------------------------------------------------------
    def lam(self, k: int) -> float:
        """Communication cost lambda(theta) = lambda_per_cell * k^theta (Eq. encoder)."""
        return self.lambda_per_cell * k

    def replace(self, **changes: Any) -> Params:
        return dataclasses.replace(self, **changes)

    # -- loading -------------------------------------------------------------
    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], *, source: str = "<mapping>") -> Params:
        """Build from a mapping (e.g. a TOML table), naming ``source`` and the field in errors."""
        known = {f.name: f for f in fields(cls)}
        kwargs: dict[str, Any] = {}
        for key, value in data.items():
            if key not in known:
                raise ConfigError(
                    f"{source}: unknown parameter {key!r} (known: {', '.join(sorted(known))})"
                )
            kwargs[key] = _coerce(source, key, known[key].type, value)
        try:
            return cls(**kwargs)
        except ConfigError as e:
            raise ConfigError(f"{source}: {e}") from None


def load_params(path: str | Path, *, table: str = "params") -> Params:
    """Read :class:`Params` from a TOML file: the ``[table]`` table if present, else top level."""
    path = Path(path)
    data = read_toml(path, ConfigError)
    section = data.get(table, data)
    if not isinstance(section, dict):
        raise ConfigError(f"{path}: [{table}] must be a table")
    return Params.from_mapping(section, source=str(path))


_INT_FIELDS = {"n_m", "n_a", "actor_view", "sensor_view", "T", "ell", "connectivity",
               "max_actor_steps", "sensor_speed", "sensor_start_radius"}
_BOOL_FIELDS = {"transmit_variance", "avoid_observed_obstacles", "encoder_prune"}
_CELL_FIELDS = {"start", "goal"}
#: String fields and their allowed values.
#: What the planner may price (actor.plan_values): Params.plan_on.
PLAN_ON_MODES = ("decode", "floor", "interval", "interval-clip", "lower", "calibrated",
                 "interval-calibrated", "clip-calibrated", "warn", "proven", "checked",
                 "majority", "majority-strict")
_CHOICE_FIELDS = {"plan_on": PLAN_ON_MODES}


def _coerce(source: str, key: str, _type: object, value: Any) -> Any:
    if key in _BOOL_FIELDS:
        if not isinstance(value, bool):
            raise ConfigError(f"{source}: field {key!r} must be true or false, got {value!r}")
        return value
    if key in _CHOICE_FIELDS:
        if not isinstance(value, str) or value not in _CHOICE_FIELDS[key]:
            raise ConfigError(f"{source}: field {key!r} must be one of "
                              f"{', '.join(_CHOICE_FIELDS[key])}, got {value!r}")
        return value
    if key in _CELL_FIELDS:
        if (
            not isinstance(value, list | tuple)
            or len(value) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) for v in value)
        ):
            raise ConfigError(f"{source}: field {key!r} must be [row, col] integers, got {value!r}")
        return (int(value[0]), int(value[1]))
    if key in _INT_FIELDS:
        if not isinstance(value, int) or isinstance(value, bool):
            raise ConfigError(f"{source}: field {key!r} must be an integer, got {value!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{source}: field {key!r} must be a number, got {value!r}")
    return float(value)


#: Largest Sensor horizon T, rounds (the paper's is 60): the Sensors send at t = 0..T and
#: the payload header carries t in 16 bits (common.codec); a route of T + 1 cells is built
#: up front.
MAX_T = 65_535


def _check(p: Params) -> None:
    def need(ok: bool, name: str, what: str) -> None:
        if not ok:
            raise ConfigError(f"field {name!r} {what}, got {getattr(p, name)!r}")

    for name in ("a", "eps", "v", "gamma", "beta", "lambda_per_cell", "vi_tol"):
        need(math.isfinite(getattr(p, name)), name, "must be finite")
    need(p.a >= 0, "a", "must be >= 0")
    need(0 <= p.eps <= 1, "eps", "must lie in [0, 1]")
    need(p.v > 0, "v", "must be > 0")
    # above 0.999 value iteration needs > ~10^4 sweeps per Sensor and round (minutes)
    need(0 < p.gamma <= 0.999, "gamma", "must lie in (0, 0.999]")
    need(0 <= p.beta <= 1, "beta", "must lie in [0, 1]")
    need(p.lambda_per_cell >= 0, "lambda_per_cell", "must be >= 0")
    need(p.n_m >= 2 and p.n_m % 2 == 0 and p.n_m <= 64, "n_m", "must be an even integer in [2, 64]")
    need(1 <= p.n_a <= 16, "n_a", "must be an integer in [1, 16]")
    for name in ("actor_view", "sensor_view"):
        side = getattr(p, name)
        need(1 <= side <= 63 and side % 2 == 1, name, "must be an odd integer in 1..63")
    need(0 <= p.T <= MAX_T, "T", f"must lie in 0..{MAX_T}")
    need(p.ell >= 0, "ell", "must be >= 0")
    need(is_int(p.sensor_speed) and p.sensor_speed >= 1, "sensor_speed",
         "must be an integer >= 1 (cells per round)")
    need(is_int(p.sensor_start_radius) and p.sensor_start_radius >= 0, "sensor_start_radius",
         "must be an integer >= 0 (cells)")
    need(p.connectivity in (4, 8), "connectivity", "must be 4 or 8")
    need(0 < p.vi_tol < 1, "vi_tol", "must lie in (0, 1)")
    need(p.max_actor_steps >= 1, "max_actor_steps", "must be >= 1")
    for name, allowed in _CHOICE_FIELDS.items():
        need(getattr(p, name) in allowed, name, f"must be one of {', '.join(allowed)}")
    for name in ("start", "goal"):
        c = getattr(p, name)
        ok = isinstance(c, tuple) and len(c) == 2 and min(c) >= 0
        need(ok, name, "must be a (row, col) >= 0")


DEFAULT_PARAMS = Params()
__all__ = ["DEFAULT_PARAMS", "ConfigError", "Params", "load_params"]

"""Where the Actor was misled: its planned path against the true map, round by round.

Only the simulator (or a mission whose processes read the true map) can say this; the
Actor itself never knows the true map. Per round: the cells of ``pi*_t`` (Eq. (path))
priced on the wrong side of ``eps`` (``P_eps`` of Eq. (cell_cost)) and how the plan
compares with the best path on the true map (:class:`RoundDiagnosis`), in cells. What they
showed: ``docs/design.md``, "Planning under compression uncertainty".
"""

from __future__ import annotations

from collections import Counter
from dataclasses import asdict, dataclass

import numpy as np

from actor.planner import plan_path
from common.grid import Cell


@dataclass(frozen=True)
class RoundDiagnosis:
    """One round's counts; cells, never costs.

    The planner priced the values ``y`` (``xhat*_t``, or what ``plan_on`` makes of it:
    :mod:`actor.plan_values`) and planned ``pi*_t``. A cell is *priced traversable* when
    ``y <= eps`` and *is* traversable when ``x <= eps`` on the true map. Counted on
    ``pi*_t`` without the Actor's own cell (``path_cells`` of them):

    * ``false_free_sensor``: priced traversable, an obstacle in truth, and the price came
      from Sensor data (a received abstraction covers the cell; the Actor has not seen it);
    * ``false_free_prior``: the same, for a cell no Sensor data cover (priced as the Actor
      prices unknown ground, as an Uninformed Actor does);
    * ``false_blocked``: priced as an obstacle, free in truth (the planner crossed it
      only because it found no other route);
    * ``sensor_cells``: cells whose price came from Sensor data, right or wrong: how far
      the data drew the plan.

    On the best path from ``p^A_t`` to the goal on the *true* map (Eq. (path) over ``x``):
    ``hidden``, its cells the planner priced as obstacles that are free in truth (a route
    the data hid); ``excess``, how many cells longer ``pi*_t`` is than that path (negative
    when the plan, ignorant of obstacles ahead, is shorter than any real route).
    """

    t: int
    path_cells: int
    false_free_sensor: int
    false_free_prior: int
    false_blocked: int
    hidden: int
    sensor_cells: int
    excess: int


def diagnose_round(
    t: int, path: tuple[Cell, ...], values: np.ndarray, truth: np.ndarray,
    covered: np.ndarray, goal: Cell, *, a: float, eps: float, connectivity: int = 4,
) -> tuple[RoundDiagnosis, np.ndarray, np.ndarray]:
    """Round ``t``'s :class:`RoundDiagnosis`, with the flat cells it counted as
    misleading on the path (``false_free_sensor`` or ``false_blocked``) and the
    ``hidden`` cells. ``values``, ``truth`` and ``covered`` (bool: a received abstraction
    covers the cell and the Actor has not observed it) are ``(H, W)``."""
    W = truth.shape[1]
    ahead = np.asarray(path[1:], dtype=np.int64).reshape(-1, 2)
    flat = ahead[:, 0] * W + ahead[:, 1]
    y, x, cov = values.reshape(-1)[flat], truth.reshape(-1)[flat], covered.reshape(-1)[flat]
    false_free = (y <= eps) & (x > eps)
    false_blocked = (y > eps) & (x <= eps)
    start = path[0]
    best = plan_path(truth, start, goal, a=a, eps=eps, connectivity=connectivity).path or ()
    b = np.asarray(best, dtype=np.int64).reshape(-1, 2)
    bflat = b[:, 0] * W + b[:, 1]
    hid = (values.reshape(-1)[bflat] > eps) & (truth.reshape(-1)[bflat] <= eps)
    rd = RoundDiagnosis(
        t=t, path_cells=len(flat),
        false_free_sensor=int(np.sum(false_free & cov)),
        false_free_prior=int(np.sum(false_free & ~cov)),
        false_blocked=int(np.sum(false_blocked)), hidden=int(np.sum(hid)),
        sensor_cells=int(np.sum(cov)), excess=len(path) - len(best),
    )
    return rd, flat[(false_free & cov) | false_blocked], bflat[hid]


def templates_sent(thetas: dict[int, list[int]],
                   positions: dict[int, list[Cell]]) -> dict[str, dict]:
    """Per Sensor: how often each template theta was sent, and where (round, row, col,
    theta) each message was sent from."""
    out = {}
    for sid in sorted(thetas):
        th = thetas[sid]
        pos = positions.get(sid, [])
        out[str(sid)] = {
            "counts": {str(k): v for k, v in sorted(Counter(th).items())},
            "sent": [[t, int(p[0]), int(p[1]), int(theta)]
                     for t, (p, theta) in enumerate(zip(pos, th, strict=False))],
        }
    return out


def episode_diagnosis(rounds: list[RoundDiagnosis], templates: dict[str, dict], *,
                      cost: float, steps: int, uninformed: tuple[float, int] | None = None,
                      codebook_k: dict[int, int] | None = None) -> dict:
    """The summary JSON's ``diagnosis``: per-round counts, totals, templates, one sentence."""
    keys = ("false_free_sensor", "false_free_prior", "false_blocked", "hidden",
            "sensor_cells", "excess")
    per = {k: [getattr(r, k) for r in rounds] for k in keys}
    misled = [r.t for r in rounds if r.false_free_sensor or r.false_blocked or r.hidden]
    out = {
        "rounds": {"t": [r.t for r in rounds], "path_cells": [r.path_cells for r in rounds],
                   **per},
        "misled_rounds": len(misled),
        "first_misled_round": misled[0] if misled else None,
        "totals": {k: int(sum(v)) for k, v in per.items()},
        "peaks": {k: int(max(v, default=0)) for k, v in per.items()},
        "rounds_with": {k: int(sum(1 for x in v if x > 0)) for k, v in per.items()},
        "templates": templates,
    }
    out["sentence"] = explain(out, cost=cost, steps=steps, uninformed=uninformed,
                              codebook_k=codebook_k)
    return out


def explain(diag: dict, *, cost: float, steps: int, uninformed: tuple[float, int] | None,
            codebook_k: dict[int, int] | None = None) -> str:
    """One sentence that explains an episode from its diagnosis."""
    counts: Counter = Counter()
    for s in diag["templates"].values():
        counts.update({int(k): v for k, v in s["counts"].items()})
    parts = []
    if uninformed is not None and uninformed[0] > 0:
        c0, s0 = uninformed
        parts.append(f"cost {cost / c0:.2f} x Uninformed ({steps} steps against {s0})")
    else:
        parts.append(f"cost {cost:.4g} in {steps} steps")
    if counts:
        total = sum(counts.values())
        theta, n = counts.most_common(1)[0]
        k = f", k = {codebook_k[theta]}" if codebook_k and theta in codebook_k else ""
        parts.append(f"the Sensors sent template {theta}{k} in {n} of {total} messages")
    t, pk = diag["totals"], diag["peaks"]
    if diag["misled_rounds"]:
        parts.append(
            f"in {diag['misled_rounds']} rounds (the first {diag['first_misled_round']}) "
            f"the plan was misled: it crossed up to {pk['false_free_sensor']} cells that "
            f"Sensor data priced traversable but are obstacles, "
            f"{pk['false_blocked']} priced as obstacles but free, and the data hid up to "
            f"{pk['hidden']} free cells of the best route")
    else:
        parts.append("no round's plan was misled by Sensor data")
    if pk["sensor_cells"]:
        drawn = diag["rounds_with"]["sensor_cells"]
        parts.append(f"in {drawn} rounds the plan ran through cells priced from Sensor data "
                     f"(up to {pk['sensor_cells']}), and it was up to {pk['excess']} cells "
                     "longer than the best route on the true map")
    if t["false_free_prior"]:
        parts.append(f"unknown cells (the prior) led it at obstacles in "
                     f"{diag['rounds_with']['false_free_prior']} rounds")
    return "; ".join(parts) + "."


def as_dicts(rounds: list[RoundDiagnosis]) -> list[dict]:
    return [asdict(r) for r in rounds]

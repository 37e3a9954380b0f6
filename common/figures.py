"""Figures (matplotlib, PNG): Fig. 7-style snapshots, decoded and uncertainty maps, bar charts.

"Fig. 7-style" (the issue's name) is the paper's fig:simulations (b)-(c), Fig. 5 of
the paper source. Colours follow it: the Actor's path so far in blue, its
predicted path in green; the Sensors' trajectories in red, orange, purple, ... (the
first in red, as in the paper).
Maps are drawn with row 0 at the top (the grid convention of common.grid).
:func:`write_episode_outputs` writes an episode's summary and figures (``tde sim --out``,
``tde actor --figures``).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Patch

from common.grid import Cell, GridMap

# distinct from each other and from the Actor's blue and green
SENSOR_COLOURS = ("#d62728", "#ff7f0e", "#9467bd", "#e377c2", "#8c564b", "#17becf")


def _xy(cells: Sequence[Cell]) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(cells, dtype=float).reshape(-1, 2)
    return a[:, 1], a[:, 0]  # x = col, y = row


def snapshot(values: np.ndarray, result, t: int, path: Path, *, title: str = "") -> Path:
    """Fig. 7-style snapshot at time step ``t``: true map, the Actor's path up to its cell
    at ``t`` (marked), the path it predicted in its last round up to ``t``, the Sensors'
    trajectories. ``t`` at or past the last step shows the end of the episode: the whole
    route the Actor took, and the goal (drawn above the Actor's last cell)."""
    if isinstance(t, bool) or not isinstance(t, int | np.integer) or t < 0:
        raise ValueError(f"snapshot time step must be an integer >= 0, got {t!r}")
    if not result.rounds and len(result.actor_path) > 1:
        raise ValueError("snapshot needs an episode run with record=True")
    last = len(result.actor_path) - 1
    t = min(int(t), last)
    rec = next((r for r in reversed(result.rounds) if r.t <= t), None)
    fig, ax = plt.subplots(figsize=(6.9, 5.2), dpi=120)
    ax.imshow(values, cmap="Greys", vmin=0, vmax=1, origin="upper")
    x, y = _xy(result.actor_path[: t + 1])
    ax.plot(x, y, "-", color="#1f77b4", lw=2.2,
            label="Actor route taken" if t == last else "Actor path so far")
    if rec is not None and t < last:
        x, y = _xy(rec.path)
        ax.plot(x, y, "--", color="#2ca02c", lw=2.0, label="Actor predicted path")
    for k, (sid, traj) in enumerate(sorted(result.sensor_trajectories.items())):
        x, y = _xy(traj[: t + 1])
        ax.plot(x, y, "-", color=SENSOR_COLOURS[k % len(SENSOR_COLOURS)], lw=1.4,
                label=f"Sensor {sid}")
        ax.plot(x[-1:], y[-1:], "o", color=SENSOR_COLOURS[k % len(SENSOR_COLOURS)], ms=5)
    sx, sy = _xy([result.actor_path[0]])
    gx, gy = _xy([result.goal])
    ax.plot(sx, sy, "s", color="#1f77b4", ms=8, label="start")
    ax.plot(gx, gy, "*", color="#2ca02c", ms=13, mec="k", label="goal", zorder=6)
    ax.plot(*_xy([result.actor_path[t]]), "o", color="#1f77b4", ms=8, mec="w", mew=1.5,
            label="Actor at the end" if t == last else "Actor now", zorder=5)
    ax.set_title(title or _snapshot_title(result, t, last))
    ax.set_xlabel("column")
    ax.set_ylabel("row")
    handles = [*ax.get_legend_handles_labels()[0], *_map_key()]
    # outside the axes, on the right: inside, it hid part of the map and of the paths
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0),
              borderaxespad=0.0, fontsize=8)
    return _save(fig, path)


def _snapshot_title(result, t: int, last: int) -> str:
    if t < last:
        return f"t = {t}"
    reached = "goal reached" if result.reached_goal else "goal not reached"
    return f"t = {t}: end of the episode ({reached})"


def _map_key() -> list[Patch]:
    """Legend entries for the map's grey scale (traversability, Greys: black = 1)."""
    return [Patch(facecolor="black", label="black: obstacle (x = 1)"),
            Patch(facecolor="white", edgecolor="0.6", label="white: free (x = 0)")]


#: Colour-bar labels and end ticks of the decoded-map panels: what black means in each.
_PANELS = (("true map x", "Greys", "black = obstacle, white = free", ("0 free", "1 obstacle")),
           ("decoded map x̂ (Actor)", "Greys", "black = obstacle, grey 0.5 = no data",
            ("0 free", "1 obstacle")),
           ("uncertainty bound h", "magma", "black = known exactly (h = 0)",
            ("0 exact", "1 unknown")))


def decoded_maps(values: np.ndarray, estimate: np.ndarray, uncertainty: np.ndarray,
                 path: Path) -> Path:
    """True map, the Actor's decoded map xhat, and its uncertainty bound h (like Fig. 1c).
    Each colour bar says what its ends mean: black is an obstacle in x and xhat, and an
    exactly known cell (h = 0) in h."""
    fig, axes = plt.subplots(1, 3, figsize=(13.5, 4.2), dpi=110)
    imgs = (values, estimate, uncertainty)
    for ax, img, (name, cmap, label, ends) in zip(axes, imgs, _PANELS, strict=True):
        im = ax.imshow(img, cmap=cmap, vmin=0, vmax=1, origin="upper")
        ax.set_title(name)
        ax.set_xlabel("column")
        ax.set_ylabel("row")
        bar = fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
        bar.set_ticks([0.0, 0.5, 1.0], labels=[ends[0], "0.5", ends[1]])
        bar.set_label(label)
    return _save(fig, path)


#: Marker colours of the templates theta = 1..10 in the diagnosis figure (tab10).
THETA_COLOURS = plt.get_cmap("tab10").colors


def diagnosis(values: np.ndarray, result, path: Path, *, eps: float,
              uninformed_path: Sequence[Cell] | None = None) -> Path:
    """Where the Actor was misled (actor.diagnosis): left, the true map with the Actor's
    path (and the Uninformed one), the cells of its plans that Sensor data priced wrongly,
    the free cells the data hid, and every message's cell coloured by its template theta;
    right, the per-round counts."""
    if result.misled_cells is None:
        raise ValueError("the diagnosis figure needs an episode run with diagnose=True")
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(13, 5.4), dpi=110,
                                 gridspec_kw={"width_ratios": [1.15, 1]})
    ax.imshow(np.asarray(values) > eps, cmap="Greys", vmin=0, vmax=1.6, origin="upper")
    W = values.shape[1]
    for cells, colour, name in ((result.misled_cells, "#d62728", "priced wrongly by Sensor data"),
                                (result.hidden_cells, "#ff7f0e", "free route the data hid")):
        if len(cells):
            ax.plot(cells % W, cells // W, "s", ms=2.5, color=colour, label=name, zorder=3)
    if uninformed_path is not None:
        ax.plot(*_xy(uninformed_path), "-", color="#17becf", lw=1.6, label="Uninformed path")
    ax.plot(*_xy(result.actor_path), "-", color="#1f77b4", lw=1.6, label="Actor path")
    sent: dict[int, list[Cell]] = {}
    for sid, traj in result.sensor_trajectories.items():
        for cell, theta in zip(traj, result.thetas.get(sid, []), strict=False):
            sent.setdefault(theta, []).append(cell)
    for theta in sorted(sent):
        ax.plot(*_xy(sent[theta]), "o", ms=3, mew=0, zorder=4,
                color=THETA_COLOURS[(theta - 1) % len(THETA_COLOURS)],
                label=f"sent theta = {theta} ({len(sent[theta])})")
    ax.plot(*_xy([result.actor_path[0]]), "s", color="#1f77b4", ms=8, label="start")
    ax.plot(*_xy([result.goal]), "*", color="#2ca02c", ms=13, mec="k", label="goal", zorder=5)
    ax.set_title("where the Actor was misled")
    ax.set_xlabel("column")
    ax.set_ylabel("row")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=7)
    t = [r.t for r in result.diagnosis]
    for key, colour in (("false_free_sensor", "#d62728"), ("false_blocked", "#9467bd"),
                        ("hidden", "#ff7f0e"), ("sensor_cells", "#2ca02c")):
        bx.plot(t, [getattr(r, key) for r in result.diagnosis], "-", lw=1.2, color=colour,
                label=key.replace("_", " "))
    bx.set_xlabel("round t")
    bx.set_ylabel("cells on the plan pi*_t")
    bx.set_title("per round (actor.diagnosis)")
    bx.legend(fontsize=8)
    bx.grid(alpha=0.3)
    return _save(fig, path)


def ratio_bars(summary: dict, path: Path) -> Path:
    """Bar chart of r_cost and r_bits per method with 95% confidence intervals."""
    labels = list(summary["methods"])
    m = summary["methods"]
    x = np.arange(len(labels))
    w = 0.38
    fig, ax = plt.subplots(figsize=(1.6 * len(labels) + 2.5, 4), dpi=120)
    for off, key, colour in ((-w / 2, "r_cost", "#1f77b4"), (w / 2, "r_bits", "#ff7f0e")):
        ax.bar(x + off, [m[k][key] for k in labels], w, yerr=[m[k][key + "_ci95"] for k in labels],
               capsize=4, color=colour, label=key)
    floor = summary.get("r_cost_floor")
    if floor is not None:  # C_opt / C_max: no method can cost less
        ax.axhline(floor, ls="--", lw=1.2, color="#1f77b4", label="r_cost floor (best path)")
    ax.set_xticks(x, labels)
    tops = [m[k][key] + m[k][key + "_ci95"] for k in labels for key in ("r_cost", "r_bits")]
    top = max([1.0, *(v for v in tops if np.isfinite(v))])
    ax.set_ylim(0, 1.3 * top)  # the band above the bars and whiskers holds the legend
    ax.set_ylabel("ratio")
    where = f" on {map_label(summary['map'])}" if summary.get("map") else ""
    ax.set_title(f"{summary['scenario']}{where}: {summary['sims']} episodes, 95% CI")
    ax.legend(loc="upper right", ncol=3, fontsize=9)
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, path)


def write_episode_outputs(out: Path, grid: GridMap, res, summary: dict,
                          snapshots: list[int]) -> None:
    """``summary.json``, the snapshots at ``snapshots`` (default: the middle) and at the
    episode's end (:func:`snapshot_steps`) and, when ``res`` has its estimate,
    ``decoded.png``, in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    for t in snapshot_steps(snapshots, res.steps):
        snapshot(grid.values, res, t, out / f"snapshot_t{t}.png")
    if res.estimate is not None:
        decoded_maps(grid.values, res.estimate, res.uncertainty, out / "decoded.png")


def snapshot_steps(snapshots: Sequence[int], steps: int) -> list[int]:
    """The time steps to draw: ``snapshots`` (default: the middle), each at most ``steps``
    (after the last step the picture no longer changes), and always the episode's end,
    ``steps``, last: the whole route and the goal."""
    wanted = list(snapshots) or [steps // 2]
    return sorted({min(int(t), steps) for t in wanted} | {steps})


def map_label(source: str) -> str:
    """A short name for a map's source string: "default map", or the file's name with
    its resampling ("Boston_0_256.map resampled to 64x64")."""
    path, sep, rest = source.partition(" resampled to ")
    name = "default map" if path.startswith("default_map(") else Path(path).name
    return name + (sep + rest if sep else "")


def _save(fig, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path

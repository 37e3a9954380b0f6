"""The figures' content: what a snapshot draws at a time step (the last one: the whole
route and the goal), what black means in each map panel, and the bar chart's range."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from common import figures
from common.maps import default_map
from common.methods import method
from common.params import Params
from sim.episode import run_episode


@pytest.fixture(scope="module")
def episode():
    params = Params().replace(T=4, ell=2)
    return run_episode(default_map(), params, method("tde"), [(10, 28), (12, 31)], record=True)


def _drawn(monkeypatch, draw) -> dict:
    """Run ``draw`` and return the saved figure's lines by label."""
    seen = {}

    def keep(fig, path):
        seen.update({ln.get_label(): ln for ln in fig.axes[0].get_lines()})
        figures.plt.close(fig)
        return path

    monkeypatch.setattr(figures, "_save", keep)
    draw()
    return seen


def _cells(line) -> list[tuple[int, int]]:
    return [(int(r), int(c)) for c, r in zip(line.get_xdata(), line.get_ydata(), strict=True)]


def test_snapshot_draws_the_path_up_to_t_and_marks_the_actor(monkeypatch, episode, tmp_path):
    t = 3
    lines = _drawn(monkeypatch, lambda: figures.snapshot(
        default_map().values, episode, t, tmp_path / "s.png"))
    assert _cells(lines["Actor path so far"]) == [tuple(c) for c in episode.actor_path[: t + 1]]
    assert _cells(lines["Actor now"]) == [tuple(episode.actor_path[t])]
    assert _cells(lines["Actor predicted path"]) == [tuple(c) for c in episode.rounds[t].path]
    assert _cells(lines["Sensor 1"])[0] == (10, 28)


def test_a_snapshot_past_the_last_round_shows_the_actor_at_the_goal(monkeypatch, episode,
                                                                   tmp_path):
    assert episode.reached_goal
    lines = _drawn(monkeypatch, lambda: figures.snapshot(
        default_map().values, episode, 10_000, tmp_path / "s.png"))
    assert _cells(lines["Actor at the end"]) == [tuple(Params().goal)]
    assert len(_cells(lines["Actor route taken"])) == episode.steps + 1
    with pytest.raises(ValueError, match=">= 0"):
        figures.snapshot(default_map().values, episode, -1, tmp_path / "s.png")


def test_the_episode_outputs_end_with_the_whole_route_and_the_goal(monkeypatch, episode,
                                                                   tmp_path):
    drawn = []

    def keep(fig, path):
        ax = fig.axes[0]
        drawn.append((Path(path).name, ax.get_title(),
                      {ln.get_label(): ln for ln in ax.get_lines()}))
        figures.plt.close(fig)
        return path

    monkeypatch.setattr(figures, "_save", keep)
    figures.write_episode_outputs(tmp_path, default_map(), episode, {}, [2, 10_000, 2])
    assert [name for name, _, _ in drawn[:2]] == ["snapshot_t2.png",
                                                  f"snapshot_t{episode.steps}.png"]
    _, title, lines = drawn[1]
    assert "end of the episode (goal reached)" in title
    assert _cells(lines["Actor route taken"]) == [tuple(c) for c in episode.actor_path]
    assert _cells(lines["goal"]) == [tuple(episode.goal)]
    assert "Actor predicted path" not in lines  # the plan is spent: the route is drawn
    for sid, traj in episode.sensor_trajectories.items():
        assert _cells(lines[f"Sensor {sid}"]) == [tuple(c) for c in traj]


def test_the_snapshot_steps_always_end_with_the_episode() -> None:
    assert figures.snapshot_steps([8, 30, 61], 283) == [8, 30, 61, 283]
    assert figures.snapshot_steps([], 10) == [5, 10]
    assert figures.snapshot_steps([400, 3], 10) == [3, 10]
    assert figures.snapshot_steps([], 0) == [0]


def test_every_map_panel_says_what_black_means(monkeypatch, tmp_path) -> None:
    seen = {}

    def keep(fig, path):
        seen["axes"] = fig.axes
        legend = fig.axes[0].get_legend()
        seen["legend"] = [t.get_text() for t in legend.get_texts()] if legend else []
        figures.plt.close(fig)
        return path

    monkeypatch.setattr(figures, "_save", keep)
    m = np.zeros((4, 4))
    figures.decoded_maps(m, m, m, tmp_path / "d.png")
    bars = [ax for ax in seen["axes"] if ax.get_ylabel().startswith("black")]
    assert [ax.get_ylabel() for ax in bars] == ["black = obstacle, white = free",
                                               "black = obstacle, grey 0.5 = no data",
                                               "black = known exactly (h = 0)"]
    assert [bars[0].get_yticklabels()[i].get_text() for i in (0, -1)] == ["0 free", "1 obstacle"]
    assert [bars[2].get_yticklabels()[i].get_text() for i in (0, -1)] == ["0 exact", "1 unknown"]
    episode = run_episode(default_map(), Params().replace(T=2, ell=2), method("tde"),
                          [(10, 28)], record=True)
    monkeypatch.setattr(figures, "_save", keep)
    figures.snapshot(default_map().values, episode, 1, tmp_path / "s.png")
    assert "black: obstacle (x = 1)" in seen["legend"]


def test_the_bar_chart_range_holds_the_tallest_whisker(monkeypatch, tmp_path):
    seen = {}

    def keep(fig, path):
        seen["ylim"] = fig.axes[0].get_ylim()
        figures.plt.close(fig)
        return path

    monkeypatch.setattr(figures, "_save", keep)
    row = {"r_cost": 0.9, "r_cost_ci95": 0.6, "r_bits": 0.2, "r_bits_ci95": 0.1}
    summary = {"scenario": "s", "sims": 2, "methods": {"A": row, "B": {**row, "r_cost": 0.3}}}
    figures.ratio_bars(summary, tmp_path / "r.png")
    assert seen["ylim"] == pytest.approx((0.0, 1.3 * 1.5))
    small = {**row, "r_cost_ci95": 0.05}
    figures.ratio_bars({**summary, "methods": {"A": small}}, tmp_path / "r.png")
    assert seen["ylim"] == pytest.approx((0.0, 1.3))


@pytest.mark.parametrize(("source", "label"), [
    ("default_map(64) from matplotlib jacksboro_fault_dem.npz", "default map"),
    ("default_map(64) from matplotlib jacksboro_fault_dem.npz resampled to 32x32",
     "default map resampled to 32x32"),
    ("/maps/Boston_0_256.map resampled to 64x64", "Boston_0_256.map resampled to 64x64"),
    ("/maps/turtlebot3_world/map.yaml", "map.yaml"),
])
def test_the_bar_chart_title_names_the_map(source, label) -> None:
    assert figures.map_label(source) == label

"""The mission TOML: defaults, what each field does, and a clear error for every bad field."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from common.grid import MapError
from common.mission import LinkConfig, Mission, MissionError, load_mission
from common.params import Params, load_params
from common.world import episode_starts

ROOT = Path(__file__).resolve().parents[2]


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "mission.toml"
    p.write_text(text)
    return p


def test_defaults_are_the_paper_and_tde_sim_defaults() -> None:
    m = Mission()
    assert m.params == Params() and m.method == "tde" and m.sensor_ids == [1, 2, 3]
    assert m.grid.shape == (64, 64)
    assert not m.link.throttled and m.link.budget() is None
    # the starts `tde sim --seed 0 --sensors 3` uses
    assert list(m.sensor_starts().values()) == episode_starts(0, 0, 3, m.grid, m.params)


def test_single_sensor_methods_default_to_one_sensor_and_refuse_more() -> None:
    assert Mission(method="as").sensor_ids == [1]
    assert Mission(method="uninformed").sensor_ids == []
    with pytest.raises(MissionError, match="exactly 1 Sensor"):
        Mission(method="fi", n_sensors=3)


def test_example_mission_loads_and_tde_sim_reads_its_params() -> None:
    path = ROOT / "deploy" / "mission.toml"
    m = load_mission(path)
    m.check()
    assert m.params == load_params(path)  # `tde sim --config deploy/mission.toml` agrees
    assert m.link_of(1).rate_bps == 64000 and m.link_of(1).bits_per_round == 2048
    # a Sensor's own link fields override the [link] table's, the others are inherited
    three = m.link_of(3)
    assert (three.rate_bps, three.bits_per_round, three.max_delay_s) == (9600, 1024, 1.0)


def test_every_field_is_read(tmp_path) -> None:
    p = write(tmp_path, """
[mission]
method = "greedy"
direction = "ccw"
seed = 7
sensors = 2
map_size = 32
round_deadline_s = 2.5
join_timeout_s = 9
actor_lost_s = 4
inbox_capacity = 16
[params]
T = 5
start = [3, 14]
goal = [20, 10]
[network]
actor_listen = ["tcp/0.0.0.0:9000"]
sensor_connect = ["tcp/10.0.0.1:9000"]
lease_ms = 500
[link]
bits_per_round = 300
[[sensor]]
id = 2
start = [10, 10]
[vehicles]
enabled = true
altitude_m = 20
""")
    m = load_mission(p)
    assert (m.method, m.direction, m.seed, m.sensor_ids) == ("greedy", "ccw", 7, [1, 2])
    assert m.grid.shape == (32, 32) and m.round_deadline_s == 2.5 and m.inbox_capacity == 16
    assert (m.join_timeout_s, m.actor_lost_s) == (9.0, 4.0)
    assert m.params.T == 5 and m.params.start == (3, 14)
    assert m.network.actor_listen == ("tcp/0.0.0.0:9000",) and m.network.lease_ms == 500
    assert m.link_of(1).bits_per_round == 300 and m.link_of(1).budget().rate_bps is None
    assert m.vehicles.enabled and m.vehicles.altitude_m == 20.0 and m.vehicles.lockstep
    starts = m.sensor_starts()
    assert starts[2] == (10, 10)
    assert starts[1] == episode_starts(7, 0, 2, m.grid, m.params)[0]
    # the default map at map_size is tde sim's --map-size: derived from the DEM at 32
    from common.maps import default_map

    assert np.array_equal(m.grid.values, default_map(32).values)


def test_map_file_is_relative_to_the_mission_file(tmp_path) -> None:
    values = np.full((20, 20), 0.1)
    np.save(tmp_path / "flat.npy", values)
    m = load_mission(write(tmp_path, 'map = "flat.npy"\n'.join(["[mission]\n", ""])
                           + '[params]\nstart = [2, 2]\ngoal = [17, 17]\n'))
    assert m.grid.shape == (20, 20) and float(m.grid.values[5, 5]) == pytest.approx(0.1)
    m.check()


@pytest.mark.parametrize(
    ("text", "needles"),
    [
        ("[mission]\nmethod = 'fast'\n", ["[mission]", "'method'", "fast"]),
        ("[mission]\nsensors = 300\n", ["'sensors'", "0..255"]),
        ("[mission]\nsensors = 'two'\n", ["'sensors'", "integer"]),
        ("[mission]\nround_deadline_s = 0\n", ["'round_deadline_s'", "positive"]),
        ("[mission]\nround_deadline_s = true\n", ["'round_deadline_s'"]),
        ("[mission]\nmap_size = [0, 3]\n", ["'map_size'"]),
        ("[mission]\ncolour = 'red'\n", ["unknown field 'colour'", "[mission]"]),
        ("[mision]\n", ["unknown field 'mision'", "top level"]),
        ("mission = 3\n", ["[mission] must be a table"]),
        ("[params]\ngamma = 2\n", ["[params]", "gamma"]),
        ("[params]\nbogus = 1\n", ["[params]", "bogus"]),
        ("[network]\nactor_listen = 'tcp/1.2.3.4:1'\n", ["[network]", "'actor_listen'"]),
        ("[network]\nlease_ms = 5\n", ["'lease_ms'"]),
        ("[link]\nrate_bps = 1000\n", ["[link]", "burst_bits"]),
        ("[link]\nrate_bps = -1\nburst_bits = 10\n", ["[link]", "'rate_bps'"]),
        ("[link]\nbits_per_round = 1.5\n", ["[link]", "'bits_per_round'"]),
        ("[link]\nbits_per_round = 64\nfit_templates = true\n", ["fit_templates", "64 bits"]),
        ("[[sensor]]\nstart = [1, 2]\n", ["[[sensor]] #1", "'id' is required"]),
        ("[[sensor]]\nid = 1\n[[sensor]]\nid = 1\n", ["[[sensor]] #2", "twice"]),
        ("[[sensor]]\nid = 4\n", ["[[sensor]] id 4", "1..3"]),
        ("[[sensor]]\nid = 1\nstart = [1]\n", ["'start'", "[row, col]"]),
        ("[[sensor]]\nid = 1\nlink = { rate_bps = 5 }\n", ["[[sensor]] #1 link", "burst"]),
        ("[vehicles]\naltitude_m = -3\n", ["[vehicles]", "'altitude_m'"]),
        ("[vehicles]\nwings = 2\n", ["[vehicles]", "'wings'"]),
        # values every launched vehicle would refuse (each Sensor then exited 2)
        ("[vehicles]\naltitude_m = 150\n", ["[vehicles]", "'altitude_m'", "at most 120 m"]),
        ("[vehicles]\nlockstep_step_s = 0.001\n", ["'lockstep_step_s'", "[0.02, 3600]"]),
        ("[vehicles]\nlockstep_step_s = 4000\n", ["'lockstep_step_s'", "got 4000"]),
        ("[vehicles]\nspeedup = 1e20\n", ["[vehicles]", "'speedup'", "at most 10000"]),
        ("[mission\n", ["not valid TOML"]),
    ],
)
def test_bad_fields_name_the_file_table_and_field(tmp_path, text, needles) -> None:
    p = write(tmp_path, text)
    with pytest.raises(MissionError) as e:
        load_mission(p)
    msg = str(e.value)
    assert str(p) in msg
    for needle in needles:
        assert needle in msg


def test_vehicle_values_at_the_limits_of_the_launched_vehicles_load(tmp_path) -> None:
    m = load_mission(write(tmp_path, "[vehicles]\naltitude_m = 120\nlockstep_step_s = 0.02\n"
                                     "speedup = 10000\n"))
    v = m.vehicles
    assert (v.altitude_m, v.lockstep_step_s, v.speedup) == (120.0, 0.02, 10000.0)


def test_overrides_are_checked_like_the_file(tmp_path) -> None:
    with pytest.raises(MissionError, match="'seed' must be an integer >= 0, got -1"):
        Mission().override(seed=-1)
    with pytest.raises(MissionError, match="'seed' must be an integer >= 0"):
        load_mission(write(tmp_path, "[mission]\nseed = -4\n"))


def test_a_codebook_the_params_cannot_address_is_refused_before_the_mission(tmp_path) -> None:
    p = write(tmp_path, "[params]\nn_a = 2\n")
    with pytest.raises(MissionError) as e:
        load_mission(p).check()
    assert str(p) in str(e.value) and "10 templates, but n_a = 2" in str(e.value)
    with pytest.raises(MissionError, match="templates are 7x7, but sensor_view = 5"):
        Mission().override(sets=("sensor_view=5",)).check()


def test_missing_file_and_directory(tmp_path) -> None:
    with pytest.raises(MissionError, match="no such mission file"):
        load_mission(tmp_path / "nope.toml")
    with pytest.raises(MissionError, match="is a directory"):
        load_mission(tmp_path)


def test_checks_that_need_the_map(tmp_path) -> None:
    edge = load_mission(write(tmp_path, "[[sensor]]\nid = 1\nstart = [1, 1]\n"))
    with pytest.raises(MissionError, match=r"Sensor 1 start \(1, 1\) is too close to the edge"):
        edge.check()
    off = Mission().override(sets=("goal=[100, 3]",))
    where = r"<defaults>: \[params\] start/goal: .*goal \(100, 3\) is off"
    with pytest.raises(MissionError, match=where):
        off.check()
    missing = load_mission(write(tmp_path, "[mission]\nmap = 'nowhere.map'\n"))
    with pytest.raises(MapError, match=r"nowhere\.map"):
        missing.check()


def test_overrides_are_those_of_tde_sim() -> None:
    m = Mission().override(seed=4, sensors=2, method="greedy", ell=3, sets=("T=7", "beta=0.5"))
    assert (m.seed, m.sensor_ids, m.method) == (4, [1, 2], "greedy")
    assert (m.params.ell, m.params.T, m.params.beta) == (3, 7, 0.5)
    assert m.params.start == Params().start  # untouched fields keep their values
    with pytest.raises(MissionError, match="KEY=VALUE"):
        Mission().override(sets=("T",))
    with pytest.raises(MissionError, match=r"command line.*gamma"):
        Mission().override(sets=("gamma=3",))
    with pytest.raises(MissionError, match="exactly 1 Sensor"):
        Mission().override(method="tde-single", sensors=2)


def test_run_params_follow_the_method() -> None:
    assert Mission().run_params().transmit_variance
    assert not Mission(method="tde-single").run_params().transmit_variance


def test_link_config_budget_and_largest_payload() -> None:
    cfg = LinkConfig(rate_bps=1000.0, burst_bits=500, bits_per_round=800)
    b = cfg.budget()
    assert (b.rate_bps, b.burst_bits, b.bits_per_round) == (1000.0, 500, 800)
    assert cfg.max_payload_bits() == 500
    assert LinkConfig(bits_per_round=64).max_payload_bits() == 64
    assert LinkConfig().max_payload_bits() is None


def test_fewer_sensors_on_the_command_line_drop_the_extra_entries() -> None:
    m = load_mission(ROOT / "deploy" / "mission.toml").override(sensors=2)
    assert m.sensor_ids == [1, 2] and 3 not in m.sensor_entries
    assert load_mission(ROOT / "deploy" / "mission.toml").link_of(3).rate_bps == 9600


def test_map_unknown_sets_the_value_of_a_ros_maps_unknown_cells(tmp_path) -> None:
    shared = ROOT / "docs" / "maps" / "turtlebot3_world"
    text = f"[mission]\nmap = '{shared / 'map.yaml'}'\n"
    default = load_mission(write(tmp_path, text)).grid.values
    wall = load_mission(write(tmp_path, text + "map_unknown = 1.0\n")).grid.values
    unknown = default == 0.5
    assert unknown.sum() > 1000  # the unmapped area around the room
    np.testing.assert_array_equal(wall[unknown], 1.0)
    np.testing.assert_array_equal(wall[~unknown], default[~unknown])
    with pytest.raises(MissionError, match="'map_unknown' must lie in"):
        load_mission(write(tmp_path, text + "map_unknown = 1.5\n"))


def test_vehicle_geometry_too_large_for_the_earth_frame_is_named_before_any_start(
        tmp_path) -> None:
    """64 cells of 2 km are 128 km across, over the vehicles' 100 km map limit: tde launch
    --vehicles and tde sensor --vehicle refuse it at once, naming the field; without
    vehicles the mission runs (the cell size is unused)."""
    import subprocess
    import sys

    p = write(tmp_path, "[mission]\nsensors = 1\n[vehicles]\ncell_size_m = 2000\n")
    m = load_mission(p)
    m.check()
    with pytest.raises(MissionError, match=r"\[vehicles\] field 'cell_size_m' \(Sensor 1's "
                                           r"vehicle\): .*128000 m across"):
        m.check_vehicles()
    Mission().check_vehicles()  # the defaults: 64 x 5 m
    for argv in (["launch", "--vehicles"], ["sensor", "--id", "1", "--vehicle",
                                            "udpout:127.0.0.1:14550"]):
        out = subprocess.run([sys.executable, "-m", "deploy.main", *argv, "--config", str(p)],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 2, out.stderr
        assert "[vehicles] field 'cell_size_m'" in out.stderr and "Traceback" not in out.stderr

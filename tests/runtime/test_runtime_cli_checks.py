"""Bad flags of ``tde actor``, ``tde sensor`` and ``tde launch`` fail at once with one line
(exit 2), before any session is opened or any mission round is run."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from common.errors import TdeError
from common.mavlink.geo import GeoFrame
from sensor.vehicle_link import VehicleLink, VehicleLinkError


def tde(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "deploy.main", *args], capture_output=True,
                          text=True, timeout=120)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["actor", "--seed", "-1"], "'seed' must be an integer >= 0"),
        (["sensor", "--id", "1", "--seed", "-2"], "'seed' must be an integer >= 0"),
        (["actor", "--out", "FILE"], "cannot create the folder"),
        (["sensor", "--id", "1", "--stats", "FILE/stats.json"], "--stats"),
        (["sensor", "--id", "1", "--start", "999,999"], "does not fit on the 64x64 map"),
        (["sensor", "--id", "1", "--connect", "tcp/127.0.0.1"], "not tcp/HOST:PORT"),
        (["sensor", "--id", "1", "--connect", "tcp/127.0.0.1:99999"], "port 0-65535"),
        (["launch", "--timeout", "nan"], "--timeout must be > 0"),
        (["launch", "--out", "FILE"], "cannot create the folder"),
        (["actor", "--set", "n_a=3"], "n_a = 3 bits address only 8"),
        (["sensor", "--id", "1", "--vehicle-signing-key-file", "FILE"], "give --vehicle too"),
        (["sensor", "--id", "1", "--vehicle", "udpout:127.0.0.1:9", "--vehicle-signing-key-file",
          "FILE"], "signing key: empty"),
        (["sensor", "--id", "1", "--vehicle", "udpout:127.0.0.1:9", "--vehicle-signing-key-file",
          "FILE/none"], "cannot read the signing key"),
    ],
)
def test_bad_runtime_flags_fail_at_once(tmp_path, args, needle) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    args = [a.replace("FILE", str(blocker)) for a in args]
    t0 = time.monotonic()
    out = tde(*args)
    assert out.returncode == 2, out.stderr
    assert needle in out.stderr and "Traceback" not in out.stderr
    assert time.monotonic() - t0 < 30  # not after a join timeout (60 s)


@pytest.mark.parametrize("endpoint", ["udpout:127.0.0.1", "udpin:127.0.0.1:99999"])
def test_a_malformed_vehicle_endpoint_is_a_typed_error(endpoint) -> None:
    link = VehicleLink(endpoint, sysid=1, geo=GeoFrame(), heartbeat_period=None)
    with pytest.raises(VehicleLinkError, match="cannot open") as e:
        link.connect()
    assert isinstance(e.value, TdeError)


@pytest.mark.parametrize("where", ["flag", "per-mode json5"])
def test_an_actor_on_port_0_prints_the_port_it_bound(tmp_path, where) -> None:
    """``READY actor`` (and the log) name the bound port, which a Sensor can then dial;
    also when the json5 file gives its listen endpoints per mode."""
    import socket

    if where == "flag":
        listen = ["--listen", "tcp/127.0.0.1:0"]
    else:
        conf = tmp_path / "actor.json5"
        conf.write_text('{mode: "peer", listen: {endpoints: {peer: ["tcp/127.0.0.1:0"], '
                        'router: ["tcp/127.0.0.1:1"]}}}')
        listen = ["--zenoh-config", str(conf)]
    p = subprocess.Popen(
        [sys.executable, "-m", "deploy.main", "actor", *listen,
         "--ready-lines", "--out", str(tmp_path / "out")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        line = p.stdout.readline().split()
        assert line[:2] == ["READY", "actor"], line
        host, port = line[2].removeprefix("tcp/").rsplit(":", 1)
        assert host == "127.0.0.1" and int(port) > 0
        with socket.create_connection((host, int(port)), timeout=5):
            pass  # the Actor's Zenoh listener is there
    finally:
        p.terminate()
        p.communicate(timeout=30)


@pytest.mark.parametrize(
    ("body", "needle"),
    [
        ("[params]\nstart = [600, 29]\n", "[params] start/goal: "),
        ('[network]\nsensor_connect = ["tcp/127.0.0.1"]\n', "[network] sensor_connect: "),
        ('[network]\nactor_listen = ["tcp/0.0.0.0:99999"]\n', "[network] actor_listen: "),
    ],
)
def test_a_bad_mission_field_is_named_with_its_file(tmp_path, body, needle) -> None:
    mission = tmp_path / "m.toml"
    mission.write_text("[mission]\nsensors = 1\n" + body)
    for role in (["actor"], ["sensor", "--id", "1"]):
        out = tde(*role, "--config", str(mission))
        assert out.returncode == 2, out.stderr
        assert f"{mission}: {needle}" in out.stderr and "Traceback" not in out.stderr


@pytest.mark.parametrize(("sensor_status", "exit_status"), [(2, 2), (-9, 2), (3, 2), (0, 0)])
def test_launch_reports_failed_sensors_and_exits_2_on_their_bad_input(
        tmp_path, monkeypatch, capsys, sensor_status, exit_status) -> None:
    """The Actor finishes without a Sensor that failed: the mission ends, but tde launch
    says which Sensor failed and why (its log's end), and any Sensor that failed (bad
    input, lost Actor, killed) makes the launch's status 2; one a fault killed on purpose
    does not (tests/faults/test_fault_command.py)."""
    import argparse

    import sim.launch as launch

    def fake_run_launch(run, mission, **_):
        (run.workdir / "logs").mkdir(parents=True, exist_ok=True)
        (run.workdir / "logs" / "sensor2.log").write_text("sensor2 ERROR the vehicle refused\n")
        return {"exit_status": {"actor": 0, "sensor1": 0, "sensor2": sensor_status},
                "sensors": {"1": {"exit_status": 0}, "2": {"exit_status": sensor_status}}}

    monkeypatch.setattr(launch, "run_launch", fake_run_launch)
    p = argparse.ArgumentParser()
    launch.add_arguments(p)
    args = p.parse_args(["--sensors", "2", "--json", "--out", str(tmp_path / "out")])
    assert launch.run(args) == exit_status
    err = capsys.readouterr().err
    if sensor_status:
        assert f"Sensor 2 exited with status {sensor_status}" in err
        assert "the vehicle refused" in err and "Sensor 1" not in err
    else:
        assert "exited" not in err

"""What ``tde actor`` and ``tde sensor`` say on stderr: a start line naming the endpoints,
the Sensors joining, the first plan, progress, and timeouts that name what was awaited and
where; ``-q`` keeps only the warnings. Real processes, with a 1 s join timeout."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from actor.runtime import reached_at
from common.transport.zenoh.endpoints import free_tcp_port

ROOT = Path(__file__).resolve().parents[2]


def _mission(tmp_path: Path, port: int, *, join_s: float = 1.0) -> Path:
    path = tmp_path / "mission.toml"
    path.write_text(f"[mission]\nsensors = 1\njoin_timeout_s = {join_s}\n[network]\n"
                    f'actor_listen = ["tcp/127.0.0.1:{port}"]\n'
                    f'sensor_connect = ["tcp/127.0.0.1:{port}"]\n')
    return path


def _start(*argv: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1"}
    return subprocess.Popen([sys.executable, "-m", "sim.runtime_cli", *argv], cwd=ROOT,
                            env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)


def _finish(p: subprocess.Popen, timeout: float = 120.0) -> tuple[int, str, str]:
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        out, err = p.communicate()
        raise AssertionError(f"still running after {timeout} s:\n{err[-3000:]}") from None
    return p.returncode, out, err


def test_the_tls_hint_comes_only_with_a_tls_endpoint() -> None:
    assert reached_at([]) == ""
    assert "tls" not in reached_at(["tcp/0.0.0.0:7447"])
    assert "tcp/0.0.0.0:7447" in reached_at(["tcp/0.0.0.0:7447"])
    assert "over tls/ says why" in reached_at(["tls/0.0.0.0:7447"])


@pytest.mark.system
def test_a_sensor_dialling_nowhere_names_the_endpoint_and_quiet_keeps_the_warning(
        tmp_path) -> None:
    port = free_tcp_port()  # nobody listens there
    mission = str(_mission(tmp_path, port))
    loud = _start("sensor", "--id", "1", "--config", mission)
    quiet = _start("sensor", "--id", "1", "--config", mission, "-q")
    status, _, err = _finish(loud)
    assert status == 3, err
    where = f"tcp/127.0.0.1:{port}"
    assert f"sensor 1: peer mode, listening on nothing, dialling {where}; waiting up to " \
           "1.0 s for the Actor" in err
    assert f"sensor 1: no Actor for 1.0 s (presence token l/a; dialling {where}); " \
           "stopping" in err
    status, _, err = _finish(quiet)
    assert status == 3, err
    assert f"no Actor for 1.0 s (presence token l/a; dialling {where})" in err
    assert " INFO " not in err, err


@pytest.mark.system
def test_actor_and_sensor_say_start_join_first_plan_and_progress(tmp_path) -> None:
    port = free_tcp_port()
    mission = str(_mission(tmp_path, port, join_s=30.0))
    common = ["--config", mission, "--set", "T=4", "--progress-every", "2"]
    actor = _start("actor", *common, "--no-baseline")
    sensor = _start("sensor", "--id", "1", *common)
    status, _, serr = _finish(sensor)
    assert status == 0, serr
    status, out, aerr = _finish(actor)
    assert status == 0, aerr
    assert "reached_goal=" in out
    assert f"actor: peer mode, listening on tcp/127.0.0.1:{port}, dialling nothing; " \
           "waiting up to 30.0 s for Sensors 1" in aerr
    assert "actor: Sensor 1 joined (1 of 1)" in aerr
    assert "actor: round 2, 1/1 payloads, actor at (" in aerr
    assert "WARNING" not in aerr, aerr
    assert "sensor 1: first plan received from the Actor, round 0 answered" in serr
    assert "sensor 1: 2 rounds answered, the last round 1 at (" in serr


@pytest.mark.system
def test_the_actors_join_timeout_names_the_missing_sensor_and_its_endpoints(tmp_path) -> None:
    port = free_tcp_port()
    actor = _start("actor", "--config", str(_mission(tmp_path, port)), "--no-baseline", "-q")
    status, out, err = _finish(actor)
    assert status == 0, err
    assert "reached_goal=" in out  # the mission went on without it
    assert "actor: starting without Sensors [1] (no presence token l/s/1 after 1.0 s; " \
           f"Sensors reach this Actor at tcp/127.0.0.1:{port})" in err
    assert "tls" not in err
    assert " INFO " not in err, err  # -q: no start line, no progress

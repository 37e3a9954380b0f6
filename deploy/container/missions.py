"""The container missions and their reference runs.

* two containers: one Actor, one Sensor on a podman network, over plain TCP
  (deploy/actor.json5, deploy/sensor.json5), the Sensor dialling the Actor by name;
* a Sensor container killed mid-mission (``podman kill``), Actor + 2 Sensors;
* deploy/compose.yaml unchanged: the Actor and 3 Sensors, mutual TLS and access control;
* the reference: ``tde launch`` with the same mission and seed, as local processes.

Each returns the Actor's summary (its ``summary.json``); the checks are in ``checks.py``.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from deploy.container.engine import CommandError, Engine, run
from deploy.container.errors import Failure

IMAGE_UID = 10001  # the Containerfile's user: mounted keys and output folders are its
MISSION_S = 300  # no mission here takes a tenth of that
KILL_AFTER_ROUND = 5


@dataclass
class Setup:
    """What every mission needs: the repository, podman, the image, where results go."""

    root: Path
    engine: Engine
    image: str
    out: Path
    network: str

    def mounts(self, *zenoh: str) -> list[str]:
        """The mission TOML and the named plain Zenoh configs, read-only, as docs say."""
        files = [("deploy/mission.toml", "/etc/tde/mission.toml")]
        files += [(f"deploy/{z}", f"/etc/tde/zenoh/{z}") for z in zenoh]
        return [a for src, dst in files for a in ("-v", f"{self.root / src}:{dst}:ro")]

    def results_dir(self, name: str) -> Path:
        """An empty folder the container user may write (mounted at /var/lib/tde/run)."""
        path = self.out / name
        shutil.rmtree(path, ignore_errors=True)
        path.mkdir(parents=True)
        os.chown(path, IMAGE_UID, -1)
        return path


def reference(setup: Setup, sensors: int | None) -> dict:
    """``tde launch --json`` of deploy/mission.toml (3 Sensors, or ``sensors``)."""
    tde = Path(sys.executable).with_name("tde")
    argv = [str(tde) if tde.exists() else "tde", "launch", "--config",
            str(setup.root / "deploy/mission.toml"), "--json", "--timeout", str(MISSION_S)]
    if sensors is not None:
        argv += ["--sensors", str(sensors)]
    name = f"reference-{sensors or 3}"
    try:
        done = run(argv, timeout=MISSION_S + 30)
    except CommandError as e:
        raise Failure(f"the reference run failed: {e}") from e
    (setup.out / f"{name}.json").write_text(done.stdout)
    return json.loads(done.stdout)


def two_containers(setup: Setup) -> dict:
    """One Actor and one Sensor container; returns the Actor's summary."""
    actor = start_actor(setup, "two", sensors=1)
    start_sensor(setup, "two", 1, sensors=1)
    return finish(setup, "two", actor, [f"{setup.engine.prefix}-two-sensor-1"])


def killed_sensor(setup: Setup) -> tuple[dict, int]:
    """Actor + 2 Sensors; Sensor 2 is killed once the Actor has finished round
    KILL_AFTER_ROUND. Returns the Actor's summary and the killed container's exit status."""
    actor = start_actor(setup, "kill", sensors=2)
    for sid in (1, 2):
        start_sensor(setup, "kill", sid, sensors=2)
    wait_for_round(setup.engine, actor, KILL_AFTER_ROUND)
    victim = f"{setup.engine.prefix}-kill-sensor-2"
    setup.engine.podman("kill", victim)
    summary = finish(setup, "kill", actor, [f"{setup.engine.prefix}-kill-sensor-1"])
    status = setup.engine.podman("wait", victim, timeout=60).stdout.strip()
    return summary, int(status)


def start_actor(setup: Setup, mission: str, sensors: int) -> str:
    name = f"{setup.engine.prefix}-{mission}-actor"
    results = setup.results_dir(mission)
    setup.engine.podman(
        "run", "-d", "--name", name, "--network", setup.network, *setup.mounts("actor.json5"),
        "-v", f"{results}:/var/lib/tde/run", setup.image,
        "actor", "--config", "/etc/tde/mission.toml", "--sensors", str(sensors),
        "--zenoh-config", "/etc/tde/zenoh/actor.json5", "--out", "/var/lib/tde/run",
        "--ready-lines", in_netns=True)
    return name


def start_sensor(setup: Setup, mission: str, sid: int, sensors: int) -> str:
    name = f"{setup.engine.prefix}-{mission}-sensor-{sid}"
    setup.engine.podman(
        "run", "-d", "--name", name, "--network", setup.network, *setup.mounts("sensor.json5"),
        setup.image, "sensor", "--id", str(sid), "--config", "/etc/tde/mission.toml",
        "--sensors", str(sensors), "--zenoh-config", "/etc/tde/zenoh/sensor.json5",
        "--connect", f"tcp/{setup.engine.prefix}-{mission}-actor:7447", in_netns=True)
    return name


def wait_for_round(engine: Engine, actor: str, t: int) -> None:
    """Until the Actor's ``ROUND t`` line (``--ready-lines``) is in its log."""
    deadline = time.monotonic() + MISSION_S
    while time.monotonic() < deadline:
        out = engine.podman("logs", actor, check=False).stdout
        if any(line.startswith(f"ROUND {t} ") for line in out.splitlines()):
            return
        if engine.podman("inspect", "--format", "{{.State.Running}}", actor,
                         check=False).stdout.strip() == "false":
            raise Failure(f"{actor} stopped before round {t}: {out.strip()[-300:]}")
        time.sleep(0.3)
    raise Failure(f"{actor}: no round {t} after {MISSION_S} s")


def finish(setup: Setup, mission: str, actor: str, sensors: list[str]) -> dict:
    """Wait for the Actor, then the Sensors; keep their logs; every one must exit 0."""
    statuses = {}
    for name in [actor, *sensors]:
        try:
            statuses[name] = setup.engine.podman("wait", name, timeout=MISSION_S).stdout.strip()
        except CommandError as e:
            raise Failure(f"{name} did not finish: {e}") from e
    keep_logs(setup, [actor, *sensors])
    bad = {n: s for n, s in statuses.items() if s != "0"}
    if bad:
        raise Failure(f"{mission} mission: containers exited with {bad} (logs in "
                      f"{setup.out / 'logs'})")
    summary = setup.out / mission / "summary.json"
    if not summary.is_file():
        raise Failure(f"{mission} mission: the Actor wrote no {summary}")
    return json.loads(summary.read_text())


def keep_logs(setup: Setup, names: list[str]) -> None:
    logs = setup.out / "logs"
    logs.mkdir(exist_ok=True)
    for name in names:
        done = setup.engine.podman("logs", name, check=False)
        (logs / f"{name.removeprefix(setup.engine.prefix + '-')}.log").write_text(
            done.stdout + done.stderr)

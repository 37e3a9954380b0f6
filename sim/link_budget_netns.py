"""``tde experiment link-budget --netns``: one episode as real processes over shaped links.

The Actor and each Sensor run in their own network namespace (:mod:`deploy.netns`), each
Sensor's uplink shaped by ``tbf`` at the rate (kbit/s), its payloads counted on time, late
or dropped as in the bus model (:func:`netns_episode`). Needs root (NetnsUnavailableError
otherwise). Set-up and measurements: ``docs/faults.md``, "The link budget".
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from common.errors import TdeError
from common.grid import Cell, GridMap
from common.params import Params
from sim.link_budget import LinkEpisode, LinkSetup

ROOT = Path(__file__).resolve().parents[1]
PORT = 7447


class NetnsEpisodeError(TdeError, RuntimeError):
    """A process of a --netns episode failed (the message has its log's tail)."""


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} to TOML")


def mission_toml(map_file: Path, params: Params, starts: Sequence[Cell], deadline_s: float
                 ) -> str:
    """The mission file of one episode: Scenario 1's Sensors at ``starts``, no baseline."""
    lines = ["[mission]", 'method = "tde"', f"sensors = {len(starts)}",
             f"map = {json.dumps(str(map_file))}", f"round_deadline_s = {deadline_s!r}",
             "join_timeout_s = 30.0", "", "[params]"]
    for name in params.__dataclass_fields__:
        value = getattr(params, name)
        if value is not None:
            lines.append(f"{name} = {_toml_value(value)}")
    for i, s in enumerate(starts, start=1):
        lines += ["", "[[sensor]]", f"id = {i}", f"start = [{s[0]}, {s[1]}]"]
    return "\n".join(lines) + "\n"


def sensor_json5(actor_address: str) -> str:
    """A Sensor's Zenoh config for a slow link: explicit endpoint, small batches, no shm."""
    return json.dumps({
        "mode": "peer",
        "listen": {"endpoints": []},
        "connect": {"endpoints": [f"tcp/{actor_address}:{PORT}"],
                    "retry": {"period_init_ms": 100, "period_max_ms": 200}},
        "scouting": {"delay": 100, "multicast": {"enabled": False},
                     "gossip": {"enabled": False}},
        "transport": {"link": {"tx": {"lease": 1000, "batch_size": 256}},
                      "shared_memory": {"enabled": False}},
    }, indent=2)


def netns_episode(grid: GridMap, params: Params, starts: Sequence[Cell],
                  setup: LinkSetup) -> LinkEpisode:
    """One episode with every Sensor's uplink shaped to ``setup.rate_kbps`` (None: unshaped).

    tbf's queue is bounded by ``max_delay_s``. The Actor uses ``deploy/actor.json5``, the
    Sensors a generated json5 (:func:`sensor_json5`) with small Zenoh batches and no shared
    memory, so the bytes really cross the shaped link without seconds of buffering (zenoh
    queues and socket buffers). The mission's round deadline is ``deadline_s``, and here it
    includes the Sensors' compute time: use about 1 s or more. Counting: on time =
    ACCEPTED; late = STALE plus what arrived after the mission's end; dropped = payloads
    the Sensors published that never reached the Actor. The tbf bucket is 10 ms at the
    rate but at least two full frames (3028 B; :attr:`deploy.netns_shaping.LinkSpec.burst`),
    so at low rates it is larger than the bus model's ``burst_s x rate``.
    """
    from deploy.netns import EmulatedNetwork, LinkSpec, check_support

    check_support()  # before the temporary folder: refused runs leave nothing behind
    spec = LinkSpec() if setup.rate_kbps is None else LinkSpec(
        rate_kbit=float(setup.rate_kbps), queue_ms=1000 * setup.max_delay_s)
    hosts = ("actor", *(f"s{i}" for i in range(1, len(starts) + 1)))
    d = Path(tempfile.mkdtemp(prefix="tde-lb-"))  # kept if the episode fails: its logs
    np.save(d / "map.npy", np.asarray(grid.values))
    (d / "mission.toml").write_text(mission_toml(d / "map.npy", params, starts,
                                                 setup.deadline_s))
    links = {h: spec for h in hosts[1:]}
    with EmulatedNetwork("tdelb", hosts=hosts, links=links) as net:
        (d / "sensor.json5").write_text(sensor_json5(net.address("actor")))
        episode = _run(net, d, len(starts))
    shutil.rmtree(d, ignore_errors=True)
    return episode


def _run(net, d: Path, n: int) -> LinkEpisode:
    cfg = ["--config", str(d / "mission.toml")]
    cli = [sys.executable, "-m", "sim.runtime_cli"]
    env = {"PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
           "PATH": "/usr/bin:/bin"}
    with open(d / "actor.log", "wb") as alog:
        actor = net.run("actor", [*cli, "actor", *cfg, "--zenoh-config",
                                  str(ROOT / "deploy" / "actor.json5"), "--json",
                                  "--no-baseline"], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                        stderr=alog)
        sensors = []
        for i in range(1, n + 1):
            with open(d / f"sensor{i}.log", "wb") as slog:
                sensors.append(net.run(f"s{i}", [
                    *cli, "sensor", "--id", str(i), *cfg, "--zenoh-config",
                    str(d / "sensor.json5"), "--stats", str(d / f"sensor{i}.json")],
                    cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=slog))
        try:
            out, _ = actor.communicate(timeout=600)
            if actor.returncode != 0:  # say so now: the Sensors would wait for it in vain
                raise NetnsEpisodeError(f"tde actor failed (logs kept in {d}): "
                                        + (d / "actor.log").read_text()[-2000:])
            for s in sensors:
                s.wait(timeout=30)
        except subprocess.TimeoutExpired as e:
            raise NetnsEpisodeError(f"--netns episode timed out (logs kept in {d})") from e
        finally:
            for proc in (actor, *sensors):
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
    s = json.loads(out.decode().strip().splitlines()[-1])
    sent = offered = 0
    for i in range(1, n + 1):
        rep = json.loads((d / f"sensor{i}.json").read_text())
        sent += len(rep["rounds"])
        offered += 8 * rep["payload_bytes_total"]
    v, rt = s["verdicts"], s["runtime"]
    return LinkEpisode(
        reached_goal=s["reached_goal"], cost=s["cost"], steps=s["steps"], bits=s["bits_total"],
        offered_bits=offered, rounds=rt["rounds_communicated"], on_time=v["accepted"],
        late=v["stale"] + rt["late_after_end"],
        dropped=max(0, sent - s["wire"]["uplink_messages"]))

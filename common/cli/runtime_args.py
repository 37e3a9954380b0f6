"""The flags every runtime command shares (the mission file and its overrides, the Zenoh
endpoints), the mission they load, the Zenoh bus they open and their ``--ready-lines``:
for ``tde actor`` (actor/cli.py), ``tde sensor`` (sensor/cli.py), ``tde launch``
(sim/launch.py) and ``tde bench round``."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Any

log = logging.getLogger("tde.runtime")


def add_mission_arguments(p: argparse.ArgumentParser) -> None:
    """Flags every runtime command shares: the mission file and its overrides."""
    p.add_argument("--config", type=Path, help="mission TOML (default: built-in defaults)")
    p.add_argument("--seed", type=int, help="seed of the Sensor starts not given in the mission")
    p.add_argument("--sensors", type=int, help="number of Sensors (ids 1..N)")
    from common.mission import METHODS

    p.add_argument("--method", choices=METHODS)
    p.add_argument("--l", dest="ell", type=int, help="MDP neighbourhood radius l")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one paper parameter, e.g. --set T=10 (repeatable)",
    )
    talk = p.add_mutually_exclusive_group()
    talk.add_argument("-v", "--verbose", action="store_true", help="log every round (stderr)")
    talk.add_argument(
        "-q",
        "--quiet",
        action="store_true",
        help="no start, join or progress lines on stderr: warnings and errors only",
    )


def mission_argv(args: argparse.Namespace) -> list[str]:
    """The mission flags of ``args`` as a command line (what launch passes to every child)."""
    out: list[str] = []
    if args.config:
        out += ["--config", str(args.config)]
    for flag, value in (
        ("--seed", args.seed),
        ("--sensors", args.sensors),
        ("--method", args.method),
        ("--l", args.ell),
    ):
        if value is not None:
            out += [flag, str(value)]
    for item in args.set:
        out += ["--set", item]
    if getattr(args, "verbose", False):
        out.append("-v")
    if getattr(args, "quiet", False):
        out.append("-q")
    return out


def load_cli_mission(args: argparse.Namespace):
    """The mission file with the command-line overrides, checked against its map."""
    from common.mission import Mission, load_mission

    mission = load_mission(args.config) if args.config else Mission()
    mission = mission.override(
        seed=args.seed, sensors=args.sensors, method=args.method, ell=args.ell, sets=tuple(args.set)
    )
    mission.check()
    return mission


def ready_line(args: argparse.Namespace, text: str) -> None:
    """Print one READY/ROUND/DONE line on stdout with ``--ready-lines`` (for tde launch)."""
    if args.ready_lines:
        print(text, flush=True)


def add_zenoh_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--zenoh-config",
        type=Path,
        metavar="FILE",
        help="Zenoh json5 config (e.g. deploy/actor.json5); flags override it",
    )
    p.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="Zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)",
    )
    p.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="Zenoh endpoint to dial, e.g. tcp/192.168.1.10:7447 (repeatable)",
    )
    p.add_argument(
        "--mode",
        choices=["peer", "client"],
        help="Zenoh mode (default peer; client when a router is in between)",
    )
    p.add_argument(
        "--progress-every",
        type=int,
        default=20,
        metavar="N",
        help="a progress line on stderr every N rounds (default 20; 0: none)",
    )
    p.add_argument(
        "--ready-lines",
        action="store_true",
        help="print READY/ROUND/DONE lines on stdout (for tde launch)",
    )
    p.add_argument(
        "--exit-with-parent",
        action="store_true",
        help="stop when the parent process dies (tde launch sets it)",
    )


def dialled(config: Any) -> list[str]:
    """The endpoints a node opened with ``config`` dials (``connect/endpoints`` of its mode)."""
    from common.transport.zenoh.config import endpoints_of, get

    return endpoints_of(config, "connect/endpoints", get(config, "mode"))


def links_text(config: Any, listening: list[str]) -> str:
    """Where a node is reachable and what it dials, for its start line: ``peer mode,
    listening on tcp/0.0.0.0:7447, dialling nothing``."""
    from common.transport.zenoh.config import get

    def names(endpoints: list[str]) -> str:
        return ", ".join(endpoints) if endpoints else "nothing"

    return (f"{get(config, 'mode') or 'peer'} mode, listening on {names(listening)}, "
            f"dialling {names(dialled(config))}")


def open_bus(args: argparse.Namespace, mission: Any, role: str, name: str):
    """A ZenohBus (peer mode by default): json5 file < mission [network] < flags.

    Returns the bus, its framing-bytes function, the endpoints it listens on and the
    ``zenoh.Config`` it was opened with."""
    from common.transport.zenoh.bus import ZenohBus, ZenohBusError, framing_bytes
    from common.transport.zenoh.config import ZenohSettings, apply, endpoints_of, get, make_config
    from common.transport.zenoh.endpoints import check_endpoint, ephemeral_port

    net = mission.network
    if not args.zenoh_config:  # the mission's endpoints, named as the file names them
        for key, endpoints in (("actor_listen", net.actor_listen),
                               ("sensor_connect", net.sensor_connect)):
            for endpoint in endpoints:
                check_endpoint(endpoint, f"{mission.source}: [network] {key}")
    if args.zenoh_config:
        listen, connect, lease = args.listen, args.connect, None
    elif role == "actor":
        listen, connect, lease = args.listen or net.actor_listen, args.connect or (), net.lease_ms
    else:
        listen, connect, lease = args.listen or (), args.connect or net.sensor_connect, net.lease_ms
    settings = ZenohSettings(
        mode=args.mode or (None if args.zenoh_config else "peer"),
        listen=tuple(listen) if listen is not None else None,
        connect=tuple(connect) if connect is not None else None,
        lease_ms=lease,
        shared_memory=None if args.zenoh_config else False,
        gossip=None if args.zenoh_config or role == "actor" else False,
    )
    config = make_config(settings, path=args.zenoh_config)
    sn = get(config, "transport/link/tx/sequence_number_resolution") or "32bit"
    endpoints = endpoints_of(config, "listen/endpoints", get(config, "mode"))
    ephemeral = any(ephemeral_port(e) for e in endpoints)
    if ephemeral:  # the only way zenoh-python tells the port it bound
        apply(config, {"adminspace/enabled": True}, origin="listen port 0")
    bus = ZenohBus(config, name=name)
    if ephemeral:
        try:
            endpoints = bus.listening_locators()
        except ZenohBusError as e:  # keep the configured endpoints, say why they show port 0
            log.warning("%s: cannot tell the bound listen port: %s", name, e)

    def framing(key: str, n: int) -> int:
        return framing_bytes(
            key, n, sn_resolution=sn if sn in ("8bit", "16bit", "32bit", "64bit") else "32bit"
        )

    return bus, framing, endpoints, config

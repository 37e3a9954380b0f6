"""``tde view``: a read-only Zenoh peer that serves a live page of the mission it watches.

It dials the Actor (``--connect tcp/ACTOR:7447``, repeatable, or ``--zenoh-config FILE``;
without either, the mission's ``[network] sensor_connect``, as ``tde sensor``), subscribes
to the Actor's views (``v``), its plans (``p``), the Sensors' payloads (``s/*``) and reads
the presence tokens (``l/**``); it declares no token and publishes nothing. ``--config
mission.toml`` gives it the true map. The page is served on ``--http HOST:PORT`` (default
127.0.0.1:8765; port 0: a free port) and the one line ``view: open http://HOST:PORT/`` on
stdout says where. It may start before or after the Actor, and outlives it: a restarted
Actor or a new mission is picked up. SIGINT/SIGTERM stop it (status 0). ``docs/viewer.md``.
Also runnable as ``python -m sim.viewer.cli``.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Any

from common.cli.lifecycle import install_stop, run_parsed, setup_logging

log = logging.getLogger("tde.view")

DEFAULT_HTTP = "127.0.0.1:8765"


def http_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:PORT`` for IPv6) with a port in 0-65535."""
    host, sep, port = text.rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if not sep or not host or not port.isascii() or not port.isdigit() or int(port) > 65535:
        raise argparse.ArgumentTypeError(f"{text!r} is not HOST:PORT with a port in 0-65535")
    return host, int(port)


def run_view(args: argparse.Namespace) -> int:
    from common.cli.runtime_args import links_text, open_bus
    from common.messages import PLAN_KEY, SENSOR_KEY_PREFIX
    from common.mission import Mission, load_mission
    from common.view_messages import VIEW_KEY
    from sim.viewer.server import ViewServer
    from sim.viewer.state import ViewerState

    setup_logging(args, "view")
    mission = load_mission(args.config) if args.config else Mission()
    truth = mission.grid.values if args.config else None
    stop = install_stop(args)
    state = ViewerState(truth)
    bus, _, listening, config = open_bus(args, mission, "viewer", "view")
    try:
        inboxes = [bus.subscribe(VIEW_KEY, capacity=1024), bus.subscribe(PLAN_KEY),
                   bus.subscribe(f"{SENSOR_KEY_PREFIX}/*", capacity=4096)]
        server = ViewServer(state, *args.http)
        try:
            log.info("view: %s; waiting for the Actor (presence token l/a)",
                     links_text(config, listening))
            print(f"view: open {server.url}", flush=True)
            watch(state, bus, inboxes, stop)
        finally:
            server.close()
    finally:
        bus.close()
    return 0


def watch(state: Any, bus: Any, inboxes: list[Any], stop: Any) -> None:
    """Feed ``state`` from ``inboxes`` and the presence tokens until ``stop``; one log line
    when the Actor appears or goes, and when a mission ends."""
    first = inboxes[0]
    present, ended = False, None
    while not stop.is_set():
        msg = first.get(timeout=0.1)
        batch = ([msg] if msg is not None else []) + [m for i in inboxes for m in i.drain()]
        for m in batch:
            state.on_message(m.key, m.payload)
        state.on_presence(bus.alive("l/**"))
        if state.actor_present != present:
            present = state.actor_present
            log.info("view: %s", "the Actor is here" if present
                     else "the Actor is gone; waiting for it (presence token l/a)")
        if state.end is not None and state.end is not ended:
            ended = state.end
            log.info("view: the mission ended after %d steps, cost %.3f, %d bits%s",
                     ended.steps, ended.cost, ended.bits_total,
                     " (interrupted)" if ended.interrupted else "")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, metavar="mission.toml",
                   help="the mission file: shows its true map in full")
    p.add_argument("--http", type=http_address, default=http_address(DEFAULT_HTTP),
                   metavar="HOST:PORT",
                   help=f"where the page is served (default {DEFAULT_HTTP}; port 0: a free one)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="Zenoh endpoint to dial, e.g. tcp/192.168.1.10:7447 (repeatable)")
    p.add_argument("--zenoh-config", type=Path, metavar="FILE",
                   help="Zenoh json5 config (e.g. deploy/client.json5); flags override it")
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on (repeatable; default none)")
    p.add_argument("--mode", choices=["peer", "client"],
                   help="Zenoh mode (default peer; client when a router is in between)")
    p.add_argument("--exit-with-parent", action="store_true",
                   help="stop when the parent process dies (sim/viewer/process.py sets it)")
    talk = p.add_mutually_exclusive_group()
    talk.add_argument("-v", "--verbose", action="store_true", help="more log lines (stderr)")
    talk.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only")
    p.set_defaults(func=run_view, command="view")


def register(sub: argparse._SubParsersAction) -> None:
    add_arguments(sub.add_parser("view", help="watch a mission live in a browser (a Zenoh peer)"))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="tde view", description=__doc__.split("\n")[0])
    add_arguments(parser)
    return run_parsed(parser, argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

"""``python -m deploy.netns_cli up|down|status``: the emulated network from a shell.

``up`` builds a network, prints every host's namespace and address (and each relay's
endpoint) and waits, tearing it all down on Ctrl-C or SIGTERM; ``down`` deletes what
crashed runs left; ``status`` lists this tool's namespaces, live or stale; ``relay`` is
internal (:func:`_cmd_relay`). Usage: ``docs/deployment.md``, "Emulated networks". Exit
status: 0 done, 2 bad input or a failed command (message on stderr), 130 Ctrl-C.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time

from common.errors import TdeError
from common.transport.tcp_relay import TcpRelay
from deploy.netns import (
    EmulatedNetwork,
    NetnsError,
    cleanup_stale,
    list_namespaces,
    namespace_pids,
    parse_link_spec,
    parse_namespace_name,
    pid_alive,
)


def _hostport(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit():
        raise NetnsError(f"{text!r}: expected HOST:PORT")
    return host, int(port)


def _cmd_relay(args: argparse.Namespace) -> int:
    """The delay relay process :meth:`EmulatedNetwork.relay` starts in the hub namespace.

    Prints ``ready PORT`` once listening and, on SIGTERM, one JSON line of the bytes it
    moved (``{"up": .., "down": .., "connections": ..}``).
    """
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    host, port = _hostport(args.listen)
    with TcpRelay(_hostport(args.target), listen_host=host, listen_port=port,
                  delay_s=args.delay_ms / 1000.0) as relay:
        print(f"ready {relay.port}", flush=True)
        while not stop.wait(0.5):
            pass
        counts = relay.counts()
    print(json.dumps({"up": counts.up, "down": counts.down, "connections": counts.connections}))
    return 0


def _parse_relay(item: str) -> tuple[str, str, int]:
    """``HOST:TARGET:PORT`` of ``--relay``, or NetnsError naming it."""
    parts = item.split(":")
    if len(parts) != 3 or not all(parts) or not parts[2].isdigit() or not 0 < int(parts[2]) < 65536:
        raise NetnsError(f"--relay {item!r}: expected HOST:TARGET:PORT, e.g. s2:actor:7447")
    return parts[0], parts[1], int(parts[2])


def _cmd_up(args: argparse.Namespace) -> int:
    links = {}
    for item in args.link:
        host, sep, spec = item.partition(":")
        if not sep:
            raise NetnsError(f"--link {item!r}: expected HOST:key=value,...")
        links[host] = parse_link_spec(spec)
    relays = [_parse_relay(item) for item in args.relay]  # all checked before any namespace
    with EmulatedNetwork(args.prefix, args.hosts.split(","), links) as net:
        print(f"hub   {net.hub:30} {net.hub_address}")
        for host in net.hosts:
            print(f"{host:5} {net.namespace(host):30} {net.address(host)}  {net.links.get(host)}")
        for host, target, port in relays:
            relay = net.relay(host, target, port)
            print(f"relay: {host} dials {relay.endpoint()} (or hub:{relay.port}) for "
                  f"{target}:{port}, {relay.delay_ms} ms each way")
        print("run: ip netns exec NAMESPACE COMMAND; Ctrl-C tears it all down", flush=True)
        while True:
            time.sleep(3600)


def _cmd_down(args: argparse.Namespace) -> int:
    """Delete the namespaces of dead creators (``--force``: also of runs still alive)."""
    for name in cleanup_stale(args.prefix, include_live=args.force):
        print(f"deleted {name}")
    return 0


def _cmd_status(args: argparse.Namespace) -> int:
    for name in list_namespaces():
        parsed = parse_namespace_name(name, args.prefix)
        if parsed is not None:
            state = "live" if pid_alive(parsed[0]) else "stale (creator gone)"
            pids = " ".join(map(str, namespace_pids(name))) or "-"
            print(f"{name:32} {state:22} processes: {pids}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m deploy.netns_cli", description="Emulated multi-host networks (root)."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    up = sub.add_parser("up", help="create a network, print it, tear it down on Ctrl-C")
    up.add_argument("--prefix", default="tde", help="namespace name prefix (default tde)")
    up.add_argument("--hosts", required=True, help="comma-separated host names: actor,s1,s2")
    up.add_argument("--link", action="append", default=[], metavar="HOST:SPEC",
                    help="rate_kbit=64,burst_bytes=3028,loss_pct=5,delay_ms=20,queue_ms=100")
    up.add_argument("--relay", action="append", default=[], metavar="HOST:TARGET:PORT",
                    help="a delay relay in the hub for HOST's connections to TARGET:PORT")
    down = sub.add_parser("down", help="delete namespaces left by crashed runs of this tool")
    down.add_argument("--prefix", default="tde")
    down.add_argument("--force", action="store_true", help="also those of running creators")
    status = sub.add_parser("status", help="list this tool's namespaces")
    status.add_argument("--prefix", default="tde")
    relay = sub.add_parser("relay", help="(internal) the delay relay process in the hub")
    relay.add_argument("--listen", required=True, metavar="HOST:PORT")
    relay.add_argument("--target", required=True, metavar="HOST:PORT")
    relay.add_argument("--delay-ms", type=float, default=0.0)
    for p, fn in ((up, _cmd_up), (down, _cmd_down), (status, _cmd_status), (relay, _cmd_relay)):
        p.set_defaults(func=fn)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except TdeError as e:
        print(f"netns {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

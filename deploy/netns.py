"""Emulated multi-host networks on one Linux machine: one network namespace per robot.

:class:`EmulatedNetwork` puts each host on a bridge in a hub namespace and shapes its link
(:class:`LinkSpec`: rate, loss, and delay through a relay; the tc, iptables and relay
pieces are in :mod:`deploy.netns_shaping`). Nothing is created in the host namespace;
teardown deletes the namespaces, and :func:`cleanup_stale` removes those a SIGKILLed run
left. Layout, units and teardown: ``docs/deployment.md``, "Emulated networks"; the CLI is
:mod:`deploy.netns_cli` (``python -m deploy.netns_cli``).
"""

from __future__ import annotations

import atexit
import contextlib
import os
import re
import secrets
import signal
import subprocess
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from deploy.netns_errors import NetnsError, NetnsUnavailableError
from deploy.netns_shaping import (
    MIN_BURST_BYTES,
    DelayRelay,
    LinkSpec,
    apply_filters,
    await_relay,
    filter_ruleset,
    parse_link_spec,
    relay_argv,
    shape_link,
)
from deploy.netns_system import (
    ETC_NETNS,
    PREFIX_RE,
    check_name,
    check_support,
    cleanup_stale,
    kill_namespace,
    list_namespaces,
    namespace_pids,
    parse_namespace_name,
    pid_alive,
    run_tool,
    terminate,
)

ROOT = Path(__file__).resolve().parents[1]

HUB = "hub"
ROBOT_IF = "eth0"
BRIDGE = "br0"
_HOST_RE = re.compile(r"[a-z][a-z0-9]{0,11}")


# ------------------------------------------------------------ signal handling
_LIVE: set[EmulatedNetwork] = set()
_SAVED_HANDLERS: dict[int, Any] = {}
_LIVE_LOCK = threading.Lock()


def _exit_on_signal(signum: int, _frame: object) -> None:
    """SIGTERM/SIGHUP become SystemExit, so ``with`` blocks and atexit tear down."""
    raise SystemExit(128 + signum)


def _track(net: EmulatedNetwork, live: bool) -> None:
    with _LIVE_LOCK:
        (_LIVE.add if live else _LIVE.discard)(net)
        if threading.current_thread() is not threading.main_thread():
            return
        if live and not _SAVED_HANDLERS:
            for sig in (signal.SIGTERM, signal.SIGHUP):
                if signal.getsignal(sig) == signal.SIG_DFL:
                    _SAVED_HANDLERS[sig] = signal.signal(sig, _exit_on_signal)
        elif not _LIVE:
            for sig, old in _SAVED_HANDLERS.items():
                signal.signal(sig, old)
            _SAVED_HANDLERS.clear()


# ------------------------------------------------------------------ network
class EmulatedNetwork:
    """Robots on private namespaces joined by a bridge::

        <prefix>-<pid>-<tag>-hub     br0 10.A.B.254/24, and the delay relays
          |-- v0 ===veth=== eth0 in <prefix>-<pid>-<tag>-<host0>   10.A.B.1/24
          |-- v1 ===veth=== eth0 in <prefix>-<pid>-<tag>-<host1>   10.A.B.2/24

    ``pid`` is the creating process (so :func:`cleanup_stale` tells crashed runs from live
    ones), ``tag`` 4 random hex digits and 10.A.B its two bytes. Every namespace's
    ``/etc/netns/<namespace>/hosts`` maps each host name and ``hub`` to its address.
    Use as a context manager (or :meth:`up` / :meth:`down`; teardown also runs at exit and
    on SIGTERM/SIGHUP). Raises :class:`NetnsUnavailableError` without root, namespaces or
    the needed tools.
    """

    def __init__(
        self,
        name_prefix: str = "tde",
        hosts: Sequence[str] = ("a", "b"),
        links: Mapping[str, LinkSpec] | None = None,
    ) -> None:
        self.prefix = check_name(name_prefix, PREFIX_RE, "name_prefix")
        self.hosts = tuple(check_name(h, _HOST_RE, "host") for h in hosts)
        if not self.hosts or len(set(self.hosts)) != len(self.hosts) or HUB in self.hosts:
            raise NetnsError(f"hosts: {list(hosts)} must be 1-200 distinct names, not {HUB!r}")
        if len(self.hosts) > 200:
            raise NetnsError(f"hosts: {len(self.hosts)} > 200")
        self.links = dict(links or {})
        if unknown := sorted(set(self.links) - set(self.hosts)):
            raise NetnsError(f"links: {unknown} are not hosts {list(self.hosts)}")
        tag = secrets.randbelow(1 << 16)
        self.tag = f"{tag:04x}"
        self.subnet = f"10.{tag >> 8}.{tag & 0xFF}"
        base = f"{self.prefix}-{os.getpid()}-{self.tag}"
        self.hub = f"{base}-{HUB}"
        self._ns = {h: f"{base}-{h}" for h in self.hosts}
        self._created: list[str] = []
        self._filtered: set[str] = set()
        self._partitioned: set[str] = set()
        self._procs: list[subprocess.Popen] = []
        self._relays: list[DelayRelay] = []
        self._lock = threading.Lock()
        self._up = False
        self._owner = os.getpid()  # a forked child must not tear down its parent's network

    # ------------------------------------------------------------ lifecycle
    def __enter__(self) -> EmulatedNetwork:
        return self.up()

    def __exit__(self, *exc: object) -> None:
        self.down()

    def up(self) -> EmulatedNetwork:
        """Create the namespaces, bridge, veths, addresses and link shaping."""
        check_support(iptables=any(s.loss_pct > 0 for s in self.links.values()))
        with self._lock:
            if self._up:
                return self
            self._up = True
        atexit.register(self.down)
        _track(self, True)
        try:
            self._build()
        except BaseException:
            self.down()
            raise
        return self

    def down(self) -> None:
        """Stop relays and processes, delete every namespace made. Idempotent."""
        with self._lock:
            if not self._up or os.getpid() != self._owner:
                return
            self._up = False
        for relay in self._relays:
            with contextlib.suppress(OSError):
                relay.stop()
        for proc in self._procs:
            with contextlib.suppress(OSError):
                terminate(proc)
        for name in reversed(self._created):
            kill_namespace(name)
        self._created.clear()
        atexit.unregister(self.down)
        _track(self, False)

    def _build(self) -> None:
        hub = self.hub
        self._add_namespace(hub)
        self._ip(hub, "link", "add", BRIDGE, "type", "bridge")
        self._ip(hub, "addr", "add", f"{self.hub_address}/24", "dev", BRIDGE)
        self._ip(hub, "link", "set", BRIDGE, "up")
        for i, host in enumerate(self.hosts):
            ns = self._ns[host]
            self._add_namespace(ns)
            self._ip(hub, "link", "add", f"v{i}", "type", "veth", "peer", "name", ROBOT_IF,
                     "netns", ns)
            self._ip(hub, "link", "set", f"v{i}", "master", BRIDGE, "up")
            self._ip(ns, "addr", "add", f"{self.address(host)}/24", "dev", ROBOT_IF)
            self._ip(ns, "link", "set", ROBOT_IF, "up")
            self._shape(host, self.links.get(host, LinkSpec()))
        self._write_hosts()
        if any(spec.loss_pct > 0 for spec in self.links.values()):
            self._sync_filters()

    def _add_namespace(self, name: str) -> None:
        run_tool(["ip", "netns", "add", name])
        self._created.append(name)
        self._ip(name, "link", "set", "lo", "up")
        # No IPv6: its neighbour discovery and MLD chatter would cross the shaped links.
        run_tool(["ip", "netns", "exec", name, "sh", "-c", "for k in all default; do "
             "echo 1 > /proc/sys/net/ipv6/conf/$k/disable_ipv6; done"], check=False)

    def _write_hosts(self) -> None:
        """Names for every namespace: ``ip netns exec`` mounts this file over /etc/hosts."""
        names = [("127.0.0.1", "localhost"), (self.hub_address, HUB)]
        names += [(self.address(h), h) for h in self.hosts]
        text = "".join(f"{addr} {name}\n" for addr, name in names)
        for ns in self._created:
            for attempt in range(3):  # another run may remove an empty /etc/netns meanwhile
                try:
                    (ETC_NETNS / ns).mkdir(parents=True, exist_ok=True)
                    (ETC_NETNS / ns / "hosts").write_text(text)
                    break
                except FileNotFoundError:
                    if attempt == 2:
                        raise

    # ------------------------------------------------------------- queries
    def namespace(self, host: str) -> str:
        """The namespace name of ``host`` (``ip netns exec <it> ...``)."""
        try:
            return self._ns[host]
        except KeyError:
            raise NetnsError(f"host {host!r} is not one of {list(self.hosts)}") from None

    def address(self, host: str) -> str:
        """The IPv4 address of ``host`` (on its ``eth0``, reachable from every other host)."""
        self.namespace(host)
        return f"{self.subnet}.{self.hosts.index(host) + 1}"

    @property
    def hub_address(self) -> str:
        """The bridge's address in the hub namespace, where the delay relays listen."""
        return f"{self.subnet}.254"

    # ------------------------------------------------------------ processes
    def run(self, host: str, argv: Sequence[str], **popen_kwargs: Any) -> subprocess.Popen:
        """Start ``argv`` inside ``host``'s namespace; it is stopped on teardown."""
        return self._run_in(self.namespace(host), argv, **popen_kwargs)

    def call(self, host: str, argv: Sequence[str], *, timeout: float = 30.0, check: bool = True):
        """Run ``argv`` in ``host``'s namespace to completion; a CompletedProcess (text)."""
        return run_tool(["ip", "netns", "exec", self.namespace(host), *argv], timeout=timeout,
                   check=check)

    def _run_in(self, ns: str, argv: Sequence[str], **popen_kwargs: Any) -> subprocess.Popen:
        if not self._up:
            raise NetnsError("the emulated network is not up")
        proc = subprocess.Popen(["ip", "netns", "exec", ns, *argv], **popen_kwargs)
        self._procs.append(proc)
        return proc

    def relay(
        self, host: str, target_host: str, target_port: int, *, delay_ms: float | None = None
    ) -> DelayRelay:
        """A TCP relay in the hub for ``host``'s connections to ``target_host:target_port``.

        The one-way delay is ``delay_ms`` or ``host``'s ``LinkSpec.delay_ms``.
        """
        self.namespace(host)
        delay = self.links.get(host, LinkSpec()).delay_ms if delay_ms is None else delay_ms
        target = f"{self.address(target_host)}:{int(target_port)}"
        proc = self._run_in(self.hub, relay_argv(self.hub_address, target, delay), cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        relay = await_relay(proc, self.hub_address, target, delay)
        self._relays.append(relay)
        return relay

    # --------------------------------------------------------- link control
    def set_link(self, host: str, spec: LinkSpec) -> None:
        """Apply ``spec``'s rate and loss to ``host``'s link now (replacing the old ones)."""
        old = self.links.get(host, LinkSpec())
        self._shape(host, spec)
        self.links[host] = spec
        if spec.loss_pct != old.loss_pct:
            self._sync_filters()

    def _shape(self, host: str, spec: LinkSpec) -> None:
        shape_link(self.namespace(host), ROBOT_IF, spec)

    def partition(self, host: str) -> None:
        """Cut ``host`` off: everything it sends or is sent is silently dropped on arrival."""
        self.namespace(host)
        self._partitioned.add(host)
        self._sync_filters()

    def heal(self, host: str) -> None:
        """Undo :meth:`partition` (loss and rate stay as set)."""
        self.namespace(host)
        self._partitioned.discard(host)
        self._sync_filters()

    def _sync_filters(self) -> None:
        """Rewrite the loss and partition chains of every namespace (one iptables-restore each).

        Drops happen only on INPUT, where they are silent (a DROP on OUTPUT would fail the
        robot's own UDP ``sendto`` with EPERM): ``host``'s uplink loss and partition apply
        where its packets arrive, its downlink loss on its own ``eth0`` input
        (:func:`deploy.netns_shaping.filter_ruleset`).
        """
        check_support(iptables=True)
        addresses = {h: self.address(h) for h in self.hosts}
        targets = [(self.hub, BRIDGE, None)] + [(self._ns[h], ROBOT_IF, h) for h in self.hosts]
        for ns, iface, own in targets:
            apply_filters(ns, filter_ruleset(
                iface=iface, own=own, addresses=addresses, links=self.links,
                partitioned=self._partitioned, hook=ns not in self._filtered))
            self._filtered.add(ns)

    def _ip(self, ns: str, *args: str) -> None:
        run_tool(["ip", "-n", ns, *args])


__all__ = [
    "ETC_NETNS",
    "MIN_BURST_BYTES",
    "DelayRelay",
    "EmulatedNetwork",
    "LinkSpec",
    "NetnsError",
    "NetnsUnavailableError",
    "check_support",
    "cleanup_stale",
    "list_namespaces",
    "namespace_pids",
    "parse_link_spec",
    "parse_namespace_name",
    "pid_alive",
]

"""Link emulation of an emulated network (:mod:`deploy.netns`): what one robot's link does.

:class:`LinkSpec` (CLI syntax: :func:`parse_link_spec`) gives the rate (:func:`shape_link`,
a ``tbf`` root qdisc on the robot's interface: its uplink; kbit = 1000 bit/s on Ethernet
frames), loss and partitions (:func:`filter_ruleset`, :func:`apply_filters`: iptables
DROPs, on INPUT only) and the delay (:class:`DelayRelay`, a userspace TCP relay in the hub
namespace: the kernel has no netem). These functions take namespace and interface names;
the namespaces and their bookkeeping belong to :class:`deploy.netns.EmulatedNetwork`.
"""

from __future__ import annotations

import contextlib
import json
import select
import signal
import subprocess
import sys
from collections.abc import Collection, Mapping
from dataclasses import dataclass, fields
from typing import Any

from common.transport.tcp_relay import RelayCounts
from deploy.netns_errors import NetnsError
from deploy.netns_system import run_tool, terminate

LOSS_CHAIN = "TDE_LOSS"
PARTITION_CHAIN = "TDE_PARTITION"
MIN_BURST_BYTES = 1514  # one full Ethernet frame (MTU 1500 + 14 B header): tbf needs >= 1


@dataclass(frozen=True, kw_only=True)
class LinkSpec:
    """How one robot's link misbehaves. Units: kbit/s (1000 bit/s), bytes, percent, ms.

    ``rate_kbit`` None = unshaped. ``burst_bytes`` (tbf bucket) defaults to 10 ms at the
    rate, at least two full frames. ``queue_ms`` is tbf's latency: a packet that would
    wait longer in the queue is dropped. ``loss_pct`` per direction; ``delay_ms`` one-way,
    applied by :meth:`deploy.netns.EmulatedNetwork.relay` only.
    """

    rate_kbit: float | None = None
    burst_bytes: int | None = None
    loss_pct: float = 0.0
    delay_ms: float = 0.0
    queue_ms: float = 100.0

    def __post_init__(self) -> None:
        if self.rate_kbit is not None and not self.rate_kbit > 0:
            raise NetnsError(f"LinkSpec.rate_kbit: must be > 0 kbit/s, got {self.rate_kbit!r}")
        if self.burst_bytes is not None and self.burst_bytes < MIN_BURST_BYTES:
            raise NetnsError(
                f"LinkSpec.burst_bytes: {self.burst_bytes} < {MIN_BURST_BYTES} (one full frame)"
            )
        if not 0.0 <= self.loss_pct <= 100.0:
            raise NetnsError(f"LinkSpec.loss_pct: must be in [0, 100], got {self.loss_pct!r}")
        if not self.delay_ms >= 0.0:
            raise NetnsError(f"LinkSpec.delay_ms: must be >= 0 ms, got {self.delay_ms!r}")
        if not self.queue_ms > 0.0:
            raise NetnsError(f"LinkSpec.queue_ms: must be > 0 ms, got {self.queue_ms!r}")

    @property
    def burst(self) -> int:
        """The tbf bucket in bytes."""
        if self.burst_bytes is not None:
            return self.burst_bytes
        ten_ms = int((self.rate_kbit or 0.0) * 1000 / 8 * 0.010)
        return max(2 * MIN_BURST_BYTES, ten_ms)


def parse_link_spec(text: str) -> LinkSpec:
    """``"rate_kbit=64,loss_pct=5,delay_ms=20"`` -> LinkSpec (CLI syntax)."""
    known = {f.name: f for f in fields(LinkSpec)}
    values: dict[str, Any] = {}
    for item in filter(None, text.split(",")):
        key, sep, raw = item.partition("=")
        if not sep or key.strip() not in known:
            raise NetnsError(f"link spec {text!r}: {item!r} is not one of {sorted(known)}=VALUE")
        try:
            values[key.strip()] = int(raw) if key.strip() == "burst_bytes" else float(raw)
        except ValueError as e:
            raise NetnsError(f"link spec {text!r}: {key}: {raw!r} is not a number") from e
    return LinkSpec(**values)


# ------------------------------------------------------------------ rate (tbf)
def shape_link(ns: str, iface: str, spec: LinkSpec) -> None:
    """Make ``iface``'s egress in namespace ``ns`` a tbf at ``spec``'s rate (or unshaped)."""
    if spec.rate_kbit is None:
        run_tool(["tc", "-n", ns, "qdisc", "del", "dev", iface, "root"], check=False)
    else:
        run_tool(["tc", "-n", ns, "qdisc", "replace", "dev", iface, "root", "tbf",
             "rate", f"{round(spec.rate_kbit * 1000)}bit", "burst", str(spec.burst),
             "latency", f"{spec.queue_ms}ms"])


# ------------------------------------------------------- loss and partitions (iptables)
def filter_ruleset(*, iface: str, own: str | None, addresses: Mapping[str, str],
                   links: Mapping[str, LinkSpec], partitioned: Collection[str],
                   hook: bool) -> str:
    """The ``iptables-restore --noflush`` input for one namespace's loss and partition chains.

    Drops happen only on INPUT, where they are silent: a DROP on OUTPUT would fail the
    robot's own UDP ``sendto`` with EPERM. So host ``h``'s uplink loss (and partition) is
    applied where its packets arrive, matching ``-s <its address>`` in every other
    namespace and the hub, and its downlink loss on its own interface's input. ``own``
    is the host whose namespace this is (None: the hub), ``addresses`` every host's
    address in order, ``hook`` adds the INPUT jumps (only the first time: they persist).
    """
    lines = ["*filter", f":{PARTITION_CHAIN} - [0:0]", f":{LOSS_CHAIN} - [0:0]"]
    if hook:
        lines += [f"-A INPUT -i {iface} -j {c}" for c in (PARTITION_CHAIN, LOSS_CHAIN)]
    for h, address in addresses.items():
        src = "" if h == own else f"-s {address}/32 "
        if h in partitioned:
            lines.append(f"-A {PARTITION_CHAIN} {src}-j DROP")
        loss = links.get(h, LinkSpec()).loss_pct
        if loss > 0:
            lines.append(f"-A {LOSS_CHAIN} {src}-m statistic --mode random "
                         f"--probability {loss / 100:.6f} -j DROP")
    return "\n".join([*lines, "COMMIT", ""])


def apply_filters(ns: str, ruleset: str) -> None:
    """Load a :func:`filter_ruleset` into namespace ``ns`` (one iptables-restore)."""
    run_tool(["ip", "netns", "exec", ns, "iptables-restore", "-w", "5", "--noflush"],
             stdin=ruleset)


# ------------------------------------------------------------------ delay (relay)
class DelayRelay:
    """A delay relay process in the hub namespace; dial :meth:`endpoint` instead of the target.

    A :class:`common.transport.tcp_relay.TcpRelay` holding each chunk ``delay_ms`` each way.
    """

    def __init__(self, proc: subprocess.Popen, address: str, port: int, delay_ms: float) -> None:
        self.proc, self.address, self.port, self.delay_ms = proc, address, port, delay_ms
        self.counts: RelayCounts | None = None

    def endpoint(self, proto: str = "tcp") -> str:
        """The Zenoh endpoint to dial, e.g. ``tcp/10.A.B.254:40123``."""
        return f"{proto}/{self.address}:{self.port}"

    def stop(self) -> RelayCounts | None:
        """Stop the relay; return the bytes it moved each way (None if it died)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            out, _ = self.proc.communicate(timeout=5.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, _ = self.proc.communicate()
        with contextlib.suppress(ValueError, IndexError, TypeError):
            self.counts = RelayCounts(**json.loads(out.strip().splitlines()[-1]))
        return self.counts


def relay_argv(listen_address: str, target: str, delay_ms: float) -> list[str]:
    """The relay (``python -m deploy.netns_cli relay``) on a free port of ``listen_address``."""
    return [sys.executable, "-m", "deploy.netns_cli", "relay", "--listen", f"{listen_address}:0",
            "--target", target, "--delay-ms", str(delay_ms)]


def await_relay(proc: subprocess.Popen, address: str, target: str, delay_ms: float,
                timeout: float = 10.0) -> DelayRelay:
    """Wait (``timeout`` s) for the relay's ``ready PORT`` line; NetnsError if it never came."""
    ready, _, _ = select.select([proc.stdout], [], [], timeout)
    line = proc.stdout.readline() if ready else ""
    if not line.startswith("ready "):
        terminate(proc)
        raise NetnsError(f"relay to {target} did not start: {line!r} {proc.stderr.read()!r}")
    return DelayRelay(proc, address, int(line.split()[1]), delay_ms)

"""``tde launch --netns``: the Actor and each Sensor in their own network namespace.

One emulated host per process (:class:`deploy.netns.EmulatedNetwork`: ``actor``, ``s1``,
``s2``, ...), each Sensor's uplink shaped by ``tbf`` at its link's ``rate_bps`` (the
Sensor's own link model still runs, on payload bits; tc counts Ethernet frames). The
children are started with ``ip netns exec``; the Actor listens on its host's address.
Network faults go through the namespaces (:class:`NetnsFaultNet`): ``partition`` drops
everything from and to the Sensor (iptables), ``drop`` is a random iptables loss on its
link (each way; TCP retransmits, so no payload is lost, only delayed), ``rate`` a new tbf
rate. Root only; the namespaces are deleted at the end, on errors, Ctrl-C and SIGTERM.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import replace
from typing import Any

from common.errors import UserError
from common.mission import Fault
from sim.launch_procs import Launch

ACTOR_PORT = 7447  # every host is its own namespace: no other process shares the port


def sensor_host(sid: int) -> str:
    return f"s{sid}"


def check_netns(mission: Any, faults: list[Fault], vehicles: bool) -> None:
    """Refuse, before anything starts, what ``--netns`` cannot do (and a user without root)."""
    from deploy.netns import NetnsUnavailableError, check_support

    try:
        check_support(iptables=True)
    except NetnsUnavailableError as e:
        raise UserError(f"--netns: {e}") from None
    if vehicles:
        raise UserError("--netns: the MAVLink vehicles run on this host's loopback; "
                        "drop --vehicles (or --netns)")
    for f in faults:
        if f.kind == "rate" and f.rate_bps is None:
            raise UserError(f"{f.origin}: fault #{f.index} (rate): with --netns the rate is "
                            "tc's: give rate_bps (bits_per_round and burst_bits alone are "
                            "the link model's)")


def link_specs(mission: Any) -> dict[str, Any]:
    """Each Sensor host's LinkSpec: its link's rate (tbf), none for an unlimited link."""
    from deploy.netns import LinkSpec

    out = {}
    for sid in mission.sensor_ids:
        link = mission.link_of(sid)
        if link.rate_bps is not None:
            out[sensor_host(sid)] = LinkSpec(rate_kbit=link.rate_bps / 1000,
                                             queue_ms=max(1.0, 1000 * link.max_delay_s))
    return out


class NetnsFaultNet:
    """The network faults through the emulated network (see the module)."""

    name = "netns"

    def __init__(self, net: Any) -> None:
        self.net = net

    def connect_for(self, sid: int, actor_port: int) -> str:
        return f"tcp/{self.net.address('actor')}:{actor_port}"

    def _spec(self, sid: int) -> Any:
        from deploy.netns import LinkSpec

        return self.net.links.get(sensor_host(sid), LinkSpec())

    def partition(self, sid: int) -> str:
        self.net.partition(sensor_host(sid))
        return "netns partition (iptables DROP)"

    def heal(self, sid: int) -> None:
        self.net.heal(sensor_host(sid))

    def drop(self, sid: int, percent: float) -> str:
        self.net.set_link(sensor_host(sid), replace(self._spec(sid), loss_pct=float(percent)))
        return "iptables random loss (each way)"

    def rate(self, sid: int, fault: Fault) -> str:
        kbit = float(fault.rate_bps) / 1000  # check_netns: given
        burst = None if fault.burst_bits is None else max(2 * 1514, fault.burst_bits // 8)
        self.net.set_link(sensor_host(sid), replace(self._spec(sid), rate_kbit=kbit,
                                                    burst_bytes=burst))
        return "tc tbf"

    def close(self) -> None:
        pass  # the namespaces go with the network


@contextlib.contextmanager
def netns_launch(launch: Launch, mission: Any) -> Iterator[NetnsFaultNet]:
    """The emulated network of ``launch``'s processes, up for the ``with`` block; the
    children are started inside their hosts' namespaces."""
    from deploy.netns import EmulatedNetwork

    hosts = ["actor", *(sensor_host(s) for s in mission.sensor_ids)]
    with EmulatedNetwork("tdel", hosts, link_specs(mission)) as net:
        fnet = NetnsFaultNet(net)
        roles = {"actor": "actor", **{f"sensor{s}": sensor_host(s) for s in mission.sensor_ids}}
        launch.prefix = lambda role: ["ip", "netns", "exec", net.namespace(roles[role])]
        launch.actor_host = net.address("actor")
        launch.actor_port = ACTOR_PORT
        launch.connect_for = fnet.connect_for
        yield fnet

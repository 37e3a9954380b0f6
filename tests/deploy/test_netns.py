"""Emulated networks (deploy/netns.py): reachability, tbf rate, iptables loss, relay delay,
teardown (normal, on error, on SIGTERM, after SIGKILL via cleanup_stale) and Zenoh across
namespaces.

The measuring programs run inside the namespaces as small Python scripts (``TOOLS`` and
its runners ``tool``/``wait_ready``/``result`` in tests/netns_helpers.py);
each test is bounded by a timeout and the network is torn down by the context manager
even when an assertion fails. Without root or namespace support the netns tests skip with
the reason, except under CI=true, where that is a failure (CI here runs as root): the
``netns_ok`` fixture of tests/netns_helpers.py, shared with the other netns tests.
"""

from __future__ import annotations

import math
import queue
import signal
import statistics
import subprocess
import sys
import textwrap
import threading
from collections.abc import Iterator

import pytest

from deploy import netns
from deploy.netns import EmulatedNetwork, LinkSpec, NetnsError, NetnsUnavailableError
from deploy.netns_shaping import filter_ruleset
from tests import netns_helpers
from tests.netns_helpers import ROOT, result, tool, wait_ready
from tests.runtime.launch_helpers import sigint_default

netns_ok = netns_helpers.netns_ok  # the shared fixture (pytest finds fixtures by name)

PREFIX = "tdetest"
PY = sys.executable

def host_links() -> set[str]:
    out = subprocess.run(["ip", "-o", "link"], capture_output=True, text=True).stdout
    return {line.split(":")[1].strip().split("@")[0] for line in out.splitlines()}


# ------------------------------------------------------------------ no root needed
def test_refuses_without_root(monkeypatch) -> None:
    monkeypatch.setattr(netns.os, "geteuid", lambda: 1000)
    with pytest.raises(NetnsUnavailableError, match="root"):
        EmulatedNetwork(PREFIX, ["a", "b"]).up()


def test_refuses_without_tools(monkeypatch) -> None:
    import deploy.netns_system as system

    monkeypatch.setattr(system.os, "geteuid", lambda: 0)
    monkeypatch.setattr(system.shutil, "which", lambda t: None if t == "tc" else "/bin/" + t)
    with pytest.raises(NetnsUnavailableError, match="tc"):
        netns.check_support()


def test_bad_descriptions_are_typed_errors() -> None:
    for bad in (["a", "a"], ["hub"], [], ["Bad!"], ["a" * 13]):
        with pytest.raises(NetnsError, match="host"):
            EmulatedNetwork(PREFIX, bad)
    with pytest.raises(NetnsError, match="name_prefix"):
        EmulatedNetwork("x-y", ["a"])
    with pytest.raises(NetnsError, match="not hosts"):
        EmulatedNetwork(PREFIX, ["a"], {"b": LinkSpec()})
    for field, kw in (("rate_kbit", {"rate_kbit": 0}), ("loss_pct", {"loss_pct": 101}),
                      ("burst_bytes", {"burst_bytes": 100}), ("delay_ms", {"delay_ms": -1})):
        with pytest.raises(NetnsError, match=field):
            LinkSpec(**kw)
    assert netns.parse_link_spec("rate_kbit=64,loss_pct=5,delay_ms=20") == LinkSpec(
        rate_kbit=64, loss_pct=5, delay_ms=20
    )
    with pytest.raises(NetnsError, match="rate_kbt"):
        netns.parse_link_spec("rate_kbt=64")
    # default bucket: 10 ms at the rate, at least two full frames
    assert LinkSpec(rate_kbit=64).burst == 2 * netns.MIN_BURST_BYTES
    assert LinkSpec(rate_kbit=8000).burst == 10_000


def test_filter_ruleset_drops_on_input_where_packets_arrive() -> None:
    """a (10.0.0.1) loses 20 %, b (10.0.0.2) is cut off; rules written out by hand."""
    addresses = {"a": "10.0.0.1", "b": "10.0.0.2"}
    kw = {"addresses": addresses, "links": {"a": LinkSpec(loss_pct=20)}, "partitioned": {"b"}}
    lossy_a = "-m statistic --mode random --probability 0.200000 -j DROP"
    head = ["*filter", ":TDE_PARTITION - [0:0]", ":TDE_LOSS - [0:0]"]
    # in a's own namespace: its downlink loss on everything, b's packets cut; jumps hooked
    assert filter_ruleset(iface="eth0", own="a", hook=True, **kw).splitlines() == [
        *head, "-A INPUT -i eth0 -j TDE_PARTITION", "-A INPUT -i eth0 -j TDE_LOSS",
        f"-A TDE_LOSS {lossy_a}", "-A TDE_PARTITION -s 10.0.0.2/32 -j DROP", "COMMIT"]
    # in the hub (jumps already there): a's uplink loss by source, b's packets cut
    assert filter_ruleset(iface="br0", own=None, hook=False, **kw).splitlines() == [
        *head, f"-A TDE_LOSS -s 10.0.0.1/32 {lossy_a}",
        "-A TDE_PARTITION -s 10.0.0.2/32 -j DROP", "COMMIT"]
    # in b's namespace: everything arriving is dropped, and a's uplink loss applies
    assert filter_ruleset(iface="eth0", own="b", hook=False, **kw).splitlines()[3:] == [
        f"-A TDE_LOSS -s 10.0.0.1/32 {lossy_a}", "-A TDE_PARTITION -j DROP", "COMMIT"]


# ------------------------------------------------------------------ namespaces
@pytest.mark.timeout(60)
@pytest.mark.netns
def test_two_hosts_reach_each_other(netns_ok) -> None:
    with EmulatedNetwork(PREFIX, ["a", "b"]) as net:
        assert net.address("a") != net.address("b")
        assert net.address("a").rsplit(".", 1)[0] == net.subnet
        # ICMP echo both ways (raw socket: root), and a TCP round trip a -> b
        ping = textwrap.dedent(
            """
            import socket, struct, sys
            s = socket.socket(socket.AF_INET, socket.SOCK_RAW, socket.IPPROTO_ICMP)
            s.settimeout(3)
            body = struct.pack("!BBHHH", 8, 0, 0, 7, 1) + b"tde!"  # even length
            c = sum(struct.unpack("!6H", body))
            c = (c >> 16) + (c & 0xFFFF); c = ~(c + (c >> 16)) & 0xFFFF
            s.sendto(body[:2] + struct.pack("!H", c) + body[4:], (sys.argv[1], 0))
            while True:
                data, (src, _) = s.recvfrom(256)
                if src == sys.argv[1] and data[20] == 0:  # echo reply
                    print("pong", src); break
            """
        )
        for src, dst in (("a", "b"), ("b", "a")):
            out = net.call(src, [PY, "-c", ping, net.address(dst)], timeout=10)
            assert out.stdout.split() == ["pong", net.address(dst)]
        server = tool(net, "b", "echo_server", 5000)
        wait_ready(server)
        rtt = result(tool(net, "a", "echo_client", net.address("b"), 5000, 20))
        assert 0 < rtt < 20  # ms, an unshaped bridge
        # names resolve inside every namespace (/etc/netns/<ns>/hosts)
        resolve = "import socket, sys; print(socket.gethostbyname(sys.argv[1]))"
        for name, addr in (("b", net.address("b")), ("hub", net.hub_address)):
            assert net.call("a", [PY, "-c", resolve, name]).stdout.strip() == addr
        # the host's namespace stays untouched: its interfaces know nothing of ours
        assert net.namespace("a") in netns.list_namespaces()
        assert net.call("a", ["ip", "-o", "link"]).stdout.count("eth0") == 1


@pytest.mark.timeout(60)
@pytest.mark.netns
def test_tbf_limits_throughput(netns_ok) -> None:
    rate_kbit = 1000.0  # 125 000 bytes/s of Ethernet frames
    link_bytes = rate_kbit * 1000 / 8
    nbytes = int(3 * link_bytes)  # ~3 s through the shaped link
    with EmulatedNetwork(PREFIX, ["a", "b", "c"], {"a": LinkSpec(rate_kbit=rate_kbit)}) as net:
        rates = {}
        for src in ("a", "c"):
            sink = tool(net, "b", "tcp_sink", 5001)
            wait_ready(sink)
            source = tool(net, src, "tcp_source", net.address("b"), 5001, nbytes)
            total, seconds = result(sink)
            assert source.wait(10) == 0 and total == nbytes
            rates[src] = total / seconds
    # TCP payload is ~96% of the frames (40 B TCP/IP + 12 B options + 14 B Ethernet per
    # 1448 B); the initial 3 kB bucket is 1% of the transfer. Shared CPU may slow it a bit.
    assert 0.80 * link_bytes < rates["a"] < 1.02 * link_bytes, rates
    assert rates["c"] > 10 * link_bytes, rates  # the unshaped host is not limited


@pytest.mark.timeout(60)
@pytest.mark.netns
def test_iptables_loss_drops_the_configured_fraction(netns_ok) -> None:
    p, n = 0.20, 2000
    with EmulatedNetwork(PREFIX, ["a", "b", "c"], {"a": LinkSpec(loss_pct=100 * p)}) as net:
        received = {}
        for src, dst in (("a", "b"), ("b", "a"), ("c", "b")):
            sink = tool(net, dst, "udp_sink", 5002, 1.0)
            wait_ready(sink)
            assert tool(net, src, "udp_source", net.address(dst), 5002, n).wait(20) == 0
            received[src, dst] = result(sink)
        net.set_link("a", LinkSpec())  # loss off again, at run time
        sink = tool(net, "b", "udp_sink", 5002, 1.0)
        wait_ready(sink)
        assert tool(net, "a", "udp_source", net.address("b"), 5002, n).wait(20) == 0
        received["a", "b", "healed"] = result(sink)
    assert received["a", "b", "healed"] == n
    # binomial: sd of the lost count is sqrt(n p (1-p)) ~ 17.9; 5 sd bounds
    bound = 5 * math.sqrt(n * p * (1 - p))
    for path in (("a", "b"), ("b", "a")):  # out of and into the lossy host
        lost = n - received[path]
        assert abs(lost - n * p) < bound, (path, lost)
    assert received["c", "b"] == n  # a clean link loses nothing: the drops are the rule's


@pytest.mark.timeout(60)
@pytest.mark.netns
def test_partition_drops_everything_until_healed(netns_ok) -> None:
    n = 200
    with EmulatedNetwork(PREFIX, ["a", "b"]) as net:
        got = []
        for step in ("partitioned", "healed"):
            if step == "partitioned":
                net.partition("a")
            else:
                net.heal("a")
            for src, dst in (("a", "b"), ("b", "a")):
                sink = tool(net, dst, "udp_sink", 5004, 0.5)
                wait_ready(sink)
                # the sender sees no error: drops happen silently where packets arrive
                assert tool(net, src, "udp_source", net.address(dst), 5004, n).wait(20) == 0
                got.append(result(sink))
    assert got == [0, 0, n, n]


@pytest.mark.timeout(60)
@pytest.mark.netns
def test_relay_adds_the_configured_delay(netns_ok) -> None:
    delay_ms = 40.0
    with EmulatedNetwork(PREFIX, ["a", "b"], {"a": LinkSpec(delay_ms=delay_ms)}) as net:
        server = tool(net, "b", "echo_server", 5003)
        wait_ready(server)
        relay = net.relay("a", "b", 5003)
        assert relay.endpoint() == f"tcp/{net.hub_address}:{relay.port}"
        rtt = result(tool(net, "a", "echo_client", relay.address, relay.port, 20))
        counts = relay.stop()
    assert 2 * delay_ms <= rtt < 2 * delay_ms + 20, rtt  # ms: delay_ms each way
    assert counts is not None and counts.up == counts.down == 4 * 20


# ------------------------------------------------------------------ teardown
@pytest.mark.timeout(60)
@pytest.mark.netns
def test_teardown_leaves_nothing_behind(netns_ok) -> None:
    links_before = host_links()
    rules_before = subprocess.run(["iptables", "-S"], capture_output=True, text=True).stdout
    net = EmulatedNetwork(PREFIX, ["a", "b"], {"a": LinkSpec(rate_kbit=64, loss_pct=5)})
    made = [net.hub, net.namespace("a"), net.namespace("b")]
    with pytest.raises(RuntimeError, match="boom"), net:
        net.partition("b")
        sleeper = net.run("a", ["sleep", "60"])
        assert set(made) <= set(netns.list_namespaces())
        raise RuntimeError("boom")
    assert not set(made) & set(netns.list_namespaces())
    assert not any((netns.ETC_NETNS / name).exists() for name in made)
    assert sleeper.poll() is not None
    assert not {"br0", "v0", "v1"} & (host_links() - links_before)
    assert subprocess.run(["iptables", "-S"], capture_output=True, text=True).stdout == (
        rules_before
    )


@pytest.fixture
def child_network(netns_ok) -> Iterator[tuple[subprocess.Popen, list[str]]]:
    """A child process holding a two-host network for 60 s, and its three namespaces.

    A child a failed test left running is SIGKILLed and its namespaces removed."""
    code = (
        "import sys, time; sys.path.insert(0, sys.argv[1])\n"
        "from deploy.netns import EmulatedNetwork\n"
        f"net = EmulatedNetwork({PREFIX!r}, ['a', 'b']).up()\n"
        "print(net.hub, net.namespace('a'), net.namespace('b'), flush=True)\n"
        "time.sleep(60)\n"
    )
    child = subprocess.Popen([PY, "-c", code, str(ROOT)], stdout=subprocess.PIPE, text=True)
    try:
        yield child, child.stdout.readline().split()
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(10)
            netns.cleanup_stale(PREFIX)


@pytest.mark.timeout(60)
@pytest.mark.netns
def test_sigterm_tears_down(child_network) -> None:
    child, names = child_network
    assert len(names) == 3 and set(names) <= set(netns.list_namespaces())
    child.send_signal(signal.SIGTERM)
    assert child.wait(20) == 128 + signal.SIGTERM
    assert not set(names) & set(netns.list_namespaces())


@pytest.mark.timeout(60)
@pytest.mark.netns
def test_cleanup_stale_removes_only_dead_runs(child_network) -> None:
    child, dead = child_network
    child.kill()  # no chance to clean up
    child.wait(10)
    assert set(dead) <= set(netns.list_namespaces())
    with EmulatedNetwork(PREFIX, ["a"]) as live:
        removed = netns.cleanup_stale(PREFIX)
        assert set(dead) <= set(removed)
        assert live.namespace("a") in netns.list_namespaces()  # a live run is kept
        assert not any(not r.startswith(PREFIX + "-") for r in removed)
    assert not set(dead) & set(netns.list_namespaces())
    assert not any((netns.ETC_NETNS / name).exists() for name in dead)


@pytest.mark.timeout(180)
@pytest.mark.netns
def test_cli_up_prints_the_network_and_ctrl_c_tears_it_down(netns_ok) -> None:
    up = subprocess.Popen(
        [PY, "-m", "deploy.netns_cli", "up", "--prefix", PREFIX, "--hosts", "actor,s1",
         "--link", "s1:rate_kbit=64,loss_pct=2", "--relay", "s1:actor:7447"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=sigint_default,
    )
    # read lines in a thread: select() on the pipe misses lines already in Python's buffer
    q: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [q.put(x) for x in up.stdout], daemon=True).start()
    try:
        lines = []
        while not (lines and lines[-1].startswith("run:")):
            try:
                lines.append(q.get(timeout=60.0))
            except queue.Empty:
                raise AssertionError((lines, up.poll())) from None
        names = [line.split()[1] for line in lines[:3]]
        assert [line.split()[0] for line in lines[:3]] == ["hub", "actor", "s1"]
        assert set(names) <= set(netns.list_namespaces())
        assert "relay: s1 dials tcp/" in lines[3]
        up.send_signal(signal.SIGINT)
        assert up.wait(30) == 130
        assert not set(names) & set(netns.list_namespaces())
    finally:
        if up.poll() is None:  # never leave a running network behind a failed check
            up.send_signal(signal.SIGINT)
            try:
                up.wait(30)
            except subprocess.TimeoutExpired:
                up.kill()
                up.wait(10)


@pytest.mark.netns
def test_cli_status_and_down_run(netns_ok) -> None:
    for cmd in (["status", "--prefix", PREFIX], ["down", "--prefix", PREFIX]):
        out = subprocess.run([PY, "-m", "deploy.netns_cli", *cmd], cwd=ROOT, capture_output=True,
                             text=True, timeout=30)
        assert out.returncode == 0, out.stderr
    bad = subprocess.run([PY, "-m", "deploy.netns_cli", "up", "--hosts", "a", "--link", "a:x=1"],
                         cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2 and "x" in bad.stderr
    for relay in ("s1:actor", "s1:actor:abc", "s1::7447", "s1:actor:70000"):
        bad = subprocess.run([PY, "-m", "deploy.netns_cli", "up", "--hosts", "actor,s1", "--relay",
                              relay], cwd=ROOT, capture_output=True, text=True, timeout=30)
        assert bad.returncode == 2, bad.stderr
        assert "expected HOST:TARGET:PORT" in bad.stderr and "Traceback" not in bad.stderr


# ------------------------------------------------------------------ zenoh across hosts
@pytest.mark.zenoh
@pytest.mark.timeout(90)
@pytest.mark.netns
def test_zenoh_pub_sub_between_namespaces(netns_ok) -> None:
    delay_ms = 60.0
    with EmulatedNetwork(PREFIX, ["actor", "s1"], {"s1": LinkSpec(delay_ms=delay_ms)}) as net:
        lat = {}
        for via_relay in (False, True):
            # fixed port 7447: the namespace is private, nothing else listens there
            sub = tool(net, "actor", "zenoh_sub", f"tcp/{net.address('actor')}:7447", 20)
            wait_ready(sub)
            endpoint = f"tcp/{net.address('actor')}:7447"
            if via_relay:
                endpoint = net.relay("s1", "actor", 7447).endpoint()
            pub = tool(net, "s1", "zenoh_pub", endpoint)
            lat[via_relay] = statistics.median(result(sub, timeout=40))
            pub.terminate()
            pub.wait(10)
    assert 0 <= lat[False] < 20, lat  # ms, same machine, one wall clock
    assert delay_ms <= lat[True] < delay_ms + 40, lat

"""Shared helpers of the network-namespace tests (tests/deploy/test_netns.py,
tests/faults/test_fault_command_netns.py, tests/deploy/test_cluster_netns.py).

Gives :data:`ROOT`, the ``netns_ok`` fixture (it skips with the reason where namespaces
cannot be made here, and fails instead under ``CI=true``: CI runs as root, so the netns
tests must run there), and the measuring programs run inside namespaces (:data:`TOOLS`,
started by :func:`tool`, awaited with :func:`wait_ready` and :func:`result`). Imported
as ``tests.netns_helpers``; a test module binds the fixture by name
(``netns_ok = netns_helpers.netns_ok``).
"""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

from deploy import netns

ROOT = Path(__file__).resolve().parents[1]

if TYPE_CHECKING:
    from deploy.netns import EmulatedNetwork


@pytest.fixture(scope="module")
def netns_ok() -> None:
    """Skip (or, under CI, fail) with the reason when namespaces cannot be made here."""
    try:
        netns.check_support(iptables=True, probe=True)
    except netns.NetnsUnavailableError as e:
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI must run the netns tests: {e}")
        pytest.skip(str(e))


# One helper program, run inside a namespace as: python -c TOOLS <tool> <args...>
TOOLS = textwrap.dedent(
    r"""
    import json, socket, statistics, sys, time
    tool, args = sys.argv[1], sys.argv[2:]

    def ready():
        print("ready", flush=True)

    if tool == "tcp_sink":  # port -> [bytes, seconds from the first byte to the sender's close]
        srv = socket.socket(); srv.bind(("0.0.0.0", int(args[0]))); srv.listen(1); ready()
        conn, _ = srv.accept(); total = len(conn.recv(65536)); t0 = time.monotonic()
        while data := conn.recv(65536):
            total += len(data)
        print(json.dumps([total, time.monotonic() - t0]))
    elif tool == "tcp_source":  # host port nbytes: send them as fast as the link takes
        s = socket.create_connection((args[0], int(args[1])), timeout=10)
        s.sendall(b"x" * int(args[2])); s.close()
    elif tool == "udp_sink":  # port quiet_s -> number of datagrams received
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, 33, 1 << 23)  # SO_RCVBUFFORCE (root): never overflow
        s.bind(("0.0.0.0", int(args[0]))); s.settimeout(float(args[1])); ready(); seen = set()
        try:
            while True:
                seen.add(s.recv(64))
        except TimeoutError:
            pass
        print(len(seen))
    elif tool == "udp_source":  # host port count: numbered datagrams, paced
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for i in range(int(args[2])):
            s.sendto(b"%08d" % i, (args[0], int(args[1])))
            if i % 50 == 49:
                time.sleep(0.005)
    elif tool == "echo_server":  # port: echo every byte back
        srv = socket.socket(); srv.bind(("0.0.0.0", int(args[0]))); srv.listen(4); ready()
        conn, _ = srv.accept(); conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        while data := conn.recv(4096):
            conn.sendall(data)
    elif tool == "echo_client":  # host port n -> median round trip in ms
        s = socket.create_connection((args[0], int(args[1])), timeout=10)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1); rtts = []
        for _ in range(int(args[2])):
            t = time.monotonic(); s.sendall(b"ping"); got = b""
            while len(got) < 4:
                got += s.recv(4)
            rtts.append((time.monotonic() - t) * 1000)
        print(json.dumps(statistics.median(rtts)))
    elif tool == "zenoh_sub":  # listen_endpoint n -> one-way latencies in ms
        import zenoh
        from common.transport.zenoh.config import ZenohSettings, make_config
        conf = make_config(ZenohSettings(listen=(args[0],), connect=()))
        lat = []
        with zenoh.open(conf) as session:
            sub = session.declare_subscriber("s/1"); ready()
            while len(lat) < int(args[1]):
                sample = sub.recv()
                lat.append((time.time() - float(sample.payload.to_string())) * 1000)
        print(json.dumps(lat))
    elif tool == "zenoh_pub":  # connect_endpoint: put the wall-clock time every 20 ms
        import zenoh
        from common.transport.zenoh.config import ZenohSettings, make_config
        conf = make_config(ZenohSettings(connect=(args[0],), listen=()))
        with zenoh.open(conf) as session:
            for _ in range(500):
                session.put("s/1", repr(time.time())); time.sleep(0.02)
    """
)


def tool(net: EmulatedNetwork, host: str, *args: object) -> subprocess.Popen:
    """Start ``TOOLS <args...>`` in ``host``'s namespace (text pipes; stopped on teardown)."""
    return net.run(host, [sys.executable, "-c", TOOLS, *map(str, args)], cwd=ROOT,
                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_ready(proc: subprocess.Popen, timeout: float = 15.0) -> None:
    """Wait (``timeout`` s) for a listening tool's ``ready`` line."""
    ready, _, _ = select.select([proc.stdout], [], [], timeout)
    line = proc.stdout.readline() if ready else ""
    assert line.strip() == "ready", f"helper did not start: {line!r} {proc.stderr.read()!r}"


def result(proc: subprocess.Popen, timeout: float = 30.0) -> Any:
    """A tool's last stdout line as JSON, once it exited with status 0."""
    out, err = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, err
    return json.loads(out.strip().splitlines()[-1])

"""A tiny userspace TCP forwarder that counts the bytes each way and can add a fixed delay.

Pure socket code (no zenoh): put :class:`TcpRelay` between two Zenoh peers to measure what
really crosses the link (payload plus Zenoh framing, inside TCP), to inject a fixed
one-way latency (the kernels we run on lack tc netem), or to cut the link for a while
(:meth:`TcpRelay.partition`: a black hole, as an iptables DROP, then :meth:`TcpRelay.heal`).
"""

from __future__ import annotations

import contextlib
import queue
import socket
import threading
import time
from dataclasses import dataclass, field

_CHUNK = 65536
_RATED_RCVBUF = 16384
_STOP = object()


@dataclass
class _Conn:
    """One forwarded connection; once ``holed`` (a partition) it forwards nothing, ever."""

    holed: bool = False
    socks: list[socket.socket] = field(default_factory=list)


@dataclass(frozen=True)
class RelayCounts:
    """A snapshot of the relay's counters (bytes of TCP payload, connections accepted)."""

    up: int
    down: int
    connections: int


class TcpRelay:
    """Forward every connection made to ``(listen_host, port)`` on to ``target``.

    ``listen_port=0`` picks a free port (read it from :attr:`port` after
    :meth:`start`). :meth:`stop` closes every socket and joins every thread;
    it is idempotent and also runs on ``__exit__``::

        with TcpRelay(("127.0.0.1", peer_port), delay_s=0.05) as relay:
            connect the other peer to f"tcp/127.0.0.1:{relay.port}"
            ... relay.bytes_up, relay.bytes_down

    ``bytes_up`` counts what the connecting side (the relay's clients) sent towards
    ``target``, ``bytes_down`` the way back, in TCP payload bytes (no IP/TCP headers). The
    delay holds each chunk ``delay_s`` seconds after it was read before it is written on;
    it does not limit throughput. ``rate_bytes_per_s`` (optional) reads each direction no
    faster than that, so the sender feels back-pressure (its socket and Zenoh queues fill).

    :meth:`partition` makes the relay a black hole: every byte of the open connections is
    read and thrown away (no FIN is passed on either), and connections made meanwhile are
    accepted but never forwarded, so both peers see silence, as behind an iptables DROP,
    and their Zenoh leases run out. :meth:`heal` forwards new connections again and closes
    the cut ones (their streams have holes; a peer still waiting on one retries at once).
    """

    def __init__(
        self,
        target: tuple[str, int],
        *,
        listen_host: str = "127.0.0.1",
        listen_port: int = 0,
        delay_s: float = 0.0,
        rate_bytes_per_s: float | None = None,
    ) -> None:
        if delay_s < 0:
            raise ValueError("delay_s must be >= 0")
        if rate_bytes_per_s is not None and rate_bytes_per_s <= 0:
            raise ValueError("rate_bytes_per_s must be > 0 (or None: unlimited)")
        self.target = target
        self.delay_s = float(delay_s)
        self.rate_bytes_per_s = rate_bytes_per_s
        self._listen_addr = (listen_host, listen_port)
        self._lock = threading.Lock()
        self._up = 0
        self._down = 0
        self._connections = 0
        self._sockets: list[socket.socket] = []
        self._threads: list[threading.Thread] = []
        self._server: socket.socket | None = None
        self._stopped = threading.Event()
        self._conns: list[_Conn] = []
        self._cut = False
        self.port = 0

    # ------------------------------------------------------------ lifecycle
    def start(self) -> TcpRelay:
        server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if self.rate_bytes_per_s is not None:  # small kernel buffer: back-pressure shows early
            server.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RATED_RCVBUF)
        server.bind(self._listen_addr)
        server.listen(16)
        server.settimeout(0.1)
        self._server = server
        self.port = server.getsockname()[1]
        self._spawn(self._accept_loop, "relay-accept")
        return self

    def stop(self) -> None:
        """Close the listener and every forwarded connection; join all threads."""
        if self._stopped.is_set():
            return
        self._stopped.set()
        with self._lock:
            socks = list(self._sockets)
        for s in socks:
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
        if self._server is not None:
            with contextlib.suppress(OSError):
                self._server.close()
        for t in list(self._threads):
            t.join(timeout=2.0)
        for s in socks:
            with contextlib.suppress(OSError):
                s.close()

    def __enter__(self) -> TcpRelay:
        return self.start() if self._server is None else self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def partition(self) -> None:
        """Black-hole every open connection and every new one until :meth:`heal`."""
        with self._lock:
            self._cut = True
            for c in self._conns:
                c.holed = True

    def heal(self) -> None:
        """Forward new connections again; close those cut by :meth:`partition`."""
        with self._lock:
            self._cut = False
            holed = [c for c in self._conns if c.holed]
            self._conns = [c for c in self._conns if not c.holed]
        for c in holed:
            for sock in c.socks:
                with contextlib.suppress(OSError):
                    sock.shutdown(socket.SHUT_RDWR)

    @property
    def partitioned(self) -> bool:
        with self._lock:
            return self._cut

    # ------------------------------------------------------------- counters
    @property
    def bytes_up(self) -> int:
        with self._lock:
            return self._up

    @property
    def bytes_down(self) -> int:
        with self._lock:
            return self._down

    def counts(self) -> RelayCounts:
        with self._lock:
            return RelayCounts(self._up, self._down, self._connections)

    def wait_idle(self, quiet_s: float = 0.1, timeout: float = 5.0) -> RelayCounts:
        """Wait until no byte moved for ``quiet_s`` seconds (or ``timeout``); return the counts."""
        deadline = time.monotonic() + timeout
        last = self.counts()
        quiet_since = time.monotonic()
        while time.monotonic() < deadline:
            time.sleep(min(0.01, quiet_s))
            now = self.counts()
            if now != last:
                last, quiet_since = now, time.monotonic()
            elif time.monotonic() - quiet_since >= quiet_s:
                break
        return last

    # ------------------------------------------------------------ internals
    def _spawn(self, fn, name: str, *args: object) -> None:
        t = threading.Thread(target=fn, args=args, name=name, daemon=True)
        self._threads.append(t)
        t.start()

    def _track(self, s: socket.socket) -> None:
        with self._lock:
            self._sockets.append(s)

    def _accept_loop(self) -> None:
        assert self._server is not None
        while not self._stopped.is_set():
            try:
                client, _ = self._server.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            self._connect(client)

    def _connect(self, client: socket.socket) -> None:
        self._track(client)
        conn = _Conn(socks=[client])
        with self._lock:
            self._conns.append(conn)
            if self._cut:  # accepted into the black hole: never forwarded
                conn.holed = True
                self._spawn(self._pump, "relay-holed", client, None, "up", None, conn)
                return
        try:
            upstream = socket.create_connection(self.target, timeout=2.0)
        except OSError:
            with contextlib.suppress(OSError):
                client.close()
            return
        upstream.settimeout(None)
        client.settimeout(None)
        for s in (client, upstream):
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._track(upstream)
        conn.socks.append(upstream)
        with self._lock:
            self._connections += 1
        self._pipe(client, upstream, "up", conn)
        self._pipe(upstream, client, "down", conn)

    def _pipe(self, src: socket.socket, dst: socket.socket, direction: str, conn: _Conn) -> None:
        if self.delay_s == 0:
            self._spawn(self._pump, f"relay-{direction}", src, dst, direction, None, conn)
            return
        held: queue.Queue = queue.Queue()
        self._spawn(self._pump, f"relay-{direction}", src, dst, direction, held, conn)
        self._spawn(self._deliver_late, f"relay-{direction}-late", dst, held, conn)

    def _count(self, direction: str, n: int) -> None:
        with self._lock:
            if direction == "up":
                self._up += n
            else:
                self._down += n

    def _pump(self, src: socket.socket, dst: socket.socket | None, direction: str, held,
              conn: _Conn) -> None:
        """Read from ``src``; write to ``dst`` now, or hand to the delay queue ``held``
        (nothing once ``conn`` is holed: the bytes are read and dropped)."""
        rate = self.rate_bytes_per_s
        chunk = _CHUNK if rate is None else max(1, min(_CHUNK, int(rate / 100)))
        started, total = time.monotonic(), 0
        try:
            while True:
                data = src.recv(chunk)
                if not data:
                    break
                if dst is None or conn.holed:
                    continue
                self._count(direction, len(data))
                total += len(data)
                if rate is not None and self._stopped.wait(
                    max(0.0, started + total / rate - time.monotonic())
                ):
                    break
                if held is None:
                    dst.sendall(data)
                else:
                    held.put((time.monotonic() + self.delay_s, data))
        except OSError:
            pass
        finally:
            if held is not None:
                held.put(_STOP)
            elif dst is not None and not conn.holed:  # a black hole passes no FIN either
                _half_close(dst)

    def _deliver_late(self, dst: socket.socket, held: queue.Queue, conn: _Conn) -> None:
        """Write each held chunk once its due time has come (a fixed one-way delay)."""
        try:
            while True:
                item = held.get()
                if item is _STOP:
                    break
                due, data = item
                wait = due - time.monotonic()
                if wait > 0 and self._stopped.wait(wait):
                    break
                if not conn.holed:
                    dst.sendall(data)
        except OSError:
            pass
        finally:
            if not conn.holed:
                _half_close(dst)


def _half_close(s: socket.socket) -> None:
    with contextlib.suppress(OSError):
        s.shutdown(socket.SHUT_WR)

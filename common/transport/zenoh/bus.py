"""The Zenoh implementation of :class:`common.transport.bus.Bus` (eclipse-zenoh 1.10).

``publish`` never stalls by default (congestion control DROP: under back-pressure zenoh
drops silently); ``flush`` is a real round trip to every reachable bus; ``close`` is
idempotent and also runs by itself at interpreter exit. Never ``fork()`` after a session
exists: start other nodes with ``subprocess`` or multiprocessing's ``spawn``. The choices
and the wire cost of a put: ``docs/runtime.md``, "The Zenoh bus".
"""

from __future__ import annotations

import atexit
import contextlib
import json
import threading
from collections import Counter
from collections.abc import Callable
from typing import Any

import zenoh

from common.errors import TdeError
from common.transport.bus import Bus, Inbox, Message, key_matches

FLUSH_PREFIX = "_f"
SN_BYTES = {"8bit": 1, "16bit": 2, "32bit": 4, "64bit": 8}

_CONGESTION = {"drop": zenoh.CongestionControl.DROP, "block": zenoh.CongestionControl.BLOCK}
_OPEN_BUSES: set[ZenohBus] = set()  # strong refs: a forgotten bus is still closed at exit


class ZenohBusError(TdeError):
    """Opening a session, a key expression or a zenoh operation failed; the message says which."""


def _varint_len(n: int) -> int:
    length = 1
    while n >= 0x80:
        n >>= 7
        length += 1
    return length


def framing_bytes(key: str, payload_len: int, *, sn_resolution: str = "32bit") -> int:
    """Upper bound of the Zenoh bytes (TCP stream) one put adds to its payload, in bytes.

    One message alone in its batch: batch length (2) + frame header (1) +
    sequence number varint + push header (1) + key (scope 1 + length varint +
    chars) + put header (1) + payload length varint. Zenoh sends the literal
    prefix of the receiver's subscription as an id, so the key often costs less
    (``docs/runtime.md``, "The Zenoh bus"); batching several messages shares the first
    three terms.
    Express adds 2, a non-default priority 4.
    """
    key_bytes = 1 + _varint_len(len(key)) + len(key.encode())
    return 2 + 1 + SN_BYTES[sn_resolution] + 1 + key_bytes + 1 + _varint_len(payload_len)


def _zerr(err: BaseException) -> str:
    return str(err).split(" at /")[0]


class ZenohBus(Bus):
    """One node on a Zenoh network (peer mode unless the config says otherwise).

    ``config`` comes from :func:`common.transport.zenoh.config.make_config`; ``express`` and a
    non-default ``priority`` are options that cost bytes (:func:`framing_bytes`). Counters:
    ``sent_messages``/``sent_payload_bytes``/``sent_framing_bytes`` per key
    (framing is the :func:`framing_bytes` bound), ``received`` messages per
    key, ``last_flush_acks`` the names of the buses that answered the last flush.
    """

    def __init__(
        self,
        config: zenoh.Config,
        *,
        name: str,
        congestion: str = "drop",
        express: bool = False,
        priority: zenoh.Priority | None = None,
        close_flush_s: float = 0.5,
    ) -> None:
        if congestion not in _CONGESTION:
            raise ZenohBusError(f"bus {name!r}: congestion must be 'drop' or 'block'")
        self.name = name
        self._put_opts: dict[str, Any] = {
            "congestion_control": _CONGESTION[congestion],
            "express": express,
        }
        self._priority = priority
        if priority is not None:
            self._put_opts["priority"] = priority
        self.close_flush_s = close_flush_s
        self._lock = threading.Lock()
        self._close_lock = threading.Lock()
        self._closed = False
        self._declared: list[Any] = []
        self._alive: set[str] = set()
        self.sent_messages: Counter[str] = Counter()
        self.sent_payload_bytes: Counter[str] = Counter()
        self.sent_framing_bytes: Counter[str] = Counter()
        self.received: Counter[str] = Counter()
        self.last_flush_acks: frozenset[str] = frozenset()
        self._sn_resolution = _sn_resolution(config)
        try:
            self.session = zenoh.open(config)
        except zenoh.ZError as e:
            raise ZenohBusError(f"bus {name!r}: cannot open zenoh session: {_zerr(e)}") from e
        _OPEN_BUSES.add(self)
        try:
            self.zid = str(self.session.zid())
            self._declare(
                self.session.liveliness().declare_subscriber(
                    "**", _direct(self._on_liveliness), history=True
                )
            )
            self._declare(
                self.session.declare_queryable(
                    f"{FLUSH_PREFIX}/{self.zid}", _direct(self._on_flush)
                )
            )
        except BaseException:
            self.close()
            raise

    # ----------------------------------------------------------- Bus API
    def publish(self, key: str, payload: bytes) -> None:
        """``session.put``; raises once closed.

        Zenoh's default priority (DATA), not express unless asked, and congestion control
        DROP unless ``congestion="block"``. DROP never stalls a node: under back-pressure
        zenoh drops silently (the link model and the round protocol absorb a missing
        payload). BLOCK may block ``put`` (up to 5 s, then zenoh closes the transport).
        """
        self._check_open()
        _check_concrete(key, "put on")
        try:
            self.session.put(key, bytes(payload), **self._put_opts)
        except zenoh.ZError as e:
            raise ZenohBusError(f"bus {self.name!r}: put on {key!r} failed: {_zerr(e)}") from e
        with self._lock:
            self.sent_messages[key] += 1
            self.sent_payload_bytes[key] += len(payload)
            self.sent_framing_bytes[key] += framing_bytes(
                key, len(payload), sn_resolution=self._sn_resolution
            )

    def subscribe(self, key_expr: str, *, capacity: int = 1024) -> Inbox:
        """A callback subscriber feeding a new bounded :class:`Inbox` (drops counted there)."""
        self._check_open()
        inbox = Inbox(capacity)

        def on_sample(sample: zenoh.Sample) -> None:
            if sample.kind != zenoh.SampleKind.PUT:
                return
            key = str(sample.key_expr)
            inbox.put(Message(key=key, payload=sample.payload.to_bytes()))
            with self._lock:
                self.received[key] += 1

        self._declare_checked(
            key_expr, lambda: self.session.declare_subscriber(key_expr, _direct(on_sample))
        )
        return inbox

    def declare_token(self, key: str) -> None:
        """A liveliness token under ``key``, alive until :meth:`close` (or this process dies)."""
        self._check_open()
        _check_concrete(key, "token")
        self._declare_checked(key, lambda: self.session.liveliness().declare_token(key))

    def alive(self, key_expr: str) -> set[str]:
        """Live token keys matching ``key_expr``, from the local liveliness view (no round trip).

        The view is one liveliness subscriber on ``**`` with ``history=True``, declared when
        the bus opens. Zenoh merges tokens with the same key: the DELETE comes when the last
        holder is gone.
        """
        with self._lock:
            return {k for k in self._alive if key_matches(key_expr, k)}

    def flush(self, timeout: float = 1.0) -> bool:
        """Round trip to every reachable ZenohBus; True if all answered within ``timeout`` s.

        On True, everything published before the call (and not dropped by
        congestion control) is in the inboxes of every bus in
        :attr:`last_flush_acks`, and every subscription and token declared here
        before the call is known to them (zenoh sends declarations at Control
        priority, above the query's): after ``subscribe()``, a ``flush()`` on
        the *subscribing* bus means publishers will route to it. A bus not yet
        connected is not covered, and an empty network gives a vacuous True.

        Every ZenohBus declares a queryable on ``_f/<zid>``; this queries ``_f/*`` (target
        ALL) on the data's priority. Zenoh keeps each priority FIFO on every link and a
        peer processes a link's messages in order, so a reply comes after that peer's
        subscriber callbacks for everything published before.
        """
        self._check_open()
        acks: set[str] = set()
        complete = True
        opts: dict[str, Any] = {} if self._priority is None else {"priority": self._priority}
        try:
            replies = self.session.get(
                f"{FLUSH_PREFIX}/*",
                target=zenoh.QueryTarget.ALL,
                consolidation=zenoh.ConsolidationMode.NONE,
                congestion_control=zenoh.CongestionControl.BLOCK,
                timeout=timeout,
                **opts,
            )
            for reply in replies:
                if reply.ok is not None:
                    acks.add(reply.ok.payload.to_string())
                else:
                    complete = False
        except zenoh.ZError as e:
            raise ZenohBusError(f"bus {self.name!r}: flush query failed: {_zerr(e)}") from e
        self.last_flush_acks = frozenset(acks)
        return complete

    def close(self) -> None:
        """Flush (bounded by ``close_flush_s``), undeclare everything, close the session.

        Idempotent. The flush comes first because ``session.close()`` discards whatever is
        still queued. Buses still open at interpreter exit are closed, flush included, by a
        hook that runs before Python joins its non-daemon threads
        (``threading._register_atexit``; a plain ``atexit`` hook would run after that join).
        """
        with self._close_lock:  # not self._lock: zenoh callbacks take that one during the flush
            if self._closed:
                return
            session = getattr(self, "session", None)
            if session is not None and self.close_flush_s > 0 and self._declared:
                with contextlib.suppress(ZenohBusError):
                    self.flush(self.close_flush_s)
            self._closed = True
            with self._lock:
                declared, self._declared = self._declared, []
            for entity in reversed(declared):
                with contextlib.suppress(zenoh.ZError):
                    entity.undeclare()
            if session is not None:
                with contextlib.suppress(zenoh.ZError):
                    session.close()
            _OPEN_BUSES.discard(self)

    @property
    def closed(self) -> bool:
        return self._closed

    def peers(self) -> set[str]:
        """Zenoh ids of the peers and routers this session has a transport to."""
        self._check_open()
        info = self.session.info
        return {str(z) for z in (*info.peers_zid(), *info.routers_zid())}

    def listening_locators(self, timeout: float = 2.0) -> list[str]:
        """The locators this session listens on, as bound (port 0 resolved), from the admin space.

        Needs ``adminspace/enabled: true`` in the config (:func:`common.cli.runtime_args.open_bus`
        sets it when a listen endpoint has port 0); zenoh-python 1.10 has no other way to
        ask. Raises :class:`ZenohBusError` if the admin space does not answer.
        """
        self._check_open()
        try:
            for reply in self.session.get(f"@/{self.zid}/*", timeout=timeout):
                if reply.ok is None:
                    continue
                try:
                    info = json.loads(reply.ok.payload.to_bytes())
                except ValueError:
                    continue  # not the session's record (e.g. gzipped metrics)
                if isinstance(info, dict) and isinstance(info.get("locators"), list):
                    return [str(loc) for loc in info["locators"]]
        except zenoh.ZError as e:
            raise ZenohBusError(f"bus {self.name!r}: admin space query failed: {_zerr(e)}") from e
        raise ZenohBusError(
            f"bus {self.name!r}: the admin space gave no locators (is adminspace/enabled set?)"
        )

    # --------------------------------------------------------- internals
    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"bus {self.name!r} is closed")

    def _declare(self, entity: Any) -> None:
        with self._lock:
            self._declared.append(entity)

    def _declare_checked(self, key: str, make: Any) -> None:
        try:
            entity = make()
        except zenoh.ZError as e:
            raise ZenohBusError(f"bus {self.name!r}: key expression {key!r}: {_zerr(e)}") from e
        self._declare(entity)

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(key)
            else:
                self._alive.discard(key)

    def _on_flush(self, query: zenoh.Query) -> None:
        query.reply(f"{FLUSH_PREFIX}/{self.zid}", self.name.encode())


def _direct(callback: Any) -> zenoh.handlers.Callback:
    """Run ``callback`` on zenoh's receiving thread, in arrival order (not in a Python thread).

    Samples and flush queries from one link then reach their callbacks in the
    order they were sent, which is what makes :meth:`ZenohBus.flush` mean
    "delivered into the inbox". The callbacks only append to a deque or a set.
    zenoh-python's default (``indirect=True``) runs each callback in its own non-daemon
    Python thread: the order between a subscriber and the flush queryable is then lost,
    and a bus left open hangs the interpreter at exit.
    """
    return zenoh.handlers.Callback(callback, indirect=False)


def _check_concrete(key: str, what: str) -> None:
    """Publishing and tokens need a key, not a pattern (the in-memory bus has the same rule)."""
    if "*" in key or "$" in key:
        raise ZenohBusError(f"{what} {key!r}: wildcards are for subscribe() and alive() only")


def _sn_resolution(config: zenoh.Config) -> str:
    try:
        value = config.get_json("transport/link/tx/sequence_number_resolution").strip('"')
    except zenoh.ZError:
        return "32bit"
    return value if value in SN_BYTES else "32bit"


def run_router(config: zenoh.Config, stop: threading.Event,
               ready: Callable[[str], None] | None = None) -> None:
    """Run a Zenoh session (normally ``mode: "router"``) until ``stop`` is set; ``ready``
    gets one line once it is open: its mode, zid and the endpoints it listens on.

    Router mode works from Python, so no ``zenohd`` binary is needed:
    ``python -m common.transport.zenoh.bus deploy/router.json5 [--listen tcp/0.0.0.0:7448]``.
    """
    try:
        session = zenoh.open(config)
    except zenoh.ZError as e:
        raise ZenohBusError(f"cannot open zenoh router session: {_zerr(e)}") from e
    try:
        if ready is not None:
            mode = json.loads(config.get_json("mode") or '"peer"')
            listen = json.loads(config.get_json("listen/endpoints") or "[]")
            ready(f"router: {mode} mode, zid {session.info.zid()}, listening on "
                  f"{', '.join(map(str, listen)) or 'nothing'}")
        stop.wait()
    finally:
        session.close()


def _close_open_buses() -> None:
    for bus in list(_OPEN_BUSES):  # a copy: close() removes itself
        with contextlib.suppress(Exception):  # exiting: one bus must not block the others
            bus.close()


def _main(argv: list[str] | None = None) -> int:
    import argparse
    import signal
    import sys

    from common.transport.zenoh.config import ZenohSettings, make_config

    parser = argparse.ArgumentParser(description="Run a Zenoh router from a json5 file")
    parser.add_argument("config", help="json5 file, e.g. deploy/router.json5")
    parser.add_argument("--listen", action="append", help="endpoint overriding the file's")
    args = parser.parse_args(argv)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        settings = ZenohSettings(listen=tuple(args.listen)) if args.listen else None
        run_router(make_config(settings, path=args.config), stop,
                   ready=lambda line: print(line, file=sys.stderr, flush=True))
    except TdeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


# Runs before the interpreter joins non-daemon threads (ThreadScheduler and user threads may
# still be publishing), so forgotten buses are flushed and closed while everything still works.
_register = getattr(threading, "_register_atexit", atexit.register)
_register(_close_open_buses)

if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(_main())

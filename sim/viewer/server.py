"""The viewer's local web server: the page, its JSON and its Server-Sent Events (stdlib).

``GET /`` the page (``page.html`` beside this file: plain HTML, JS and canvas, nothing
fetched from elsewhere), ``/state`` :meth:`ViewerState.snapshot` as JSON, ``/maps`` the
maps (:meth:`ViewerState.maps`), ``/events`` a Server-Sent-Events stream with one
``state`` event per change (at most every ``min_interval_s``) and a comment line every
15 s so proxies keep it open. :class:`ViewServer` runs :class:`http.server.
ThreadingHTTPServer` in a daemon thread; :meth:`ViewServer.close` ends the streams and
the server.
"""

from __future__ import annotations

import json
import logging
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

from common.errors import TdeError
from sim.viewer.state import ViewerState

PAGE = Path(__file__).with_name("page.html")
KEEPALIVE_S = 15.0

log = logging.getLogger("tde.view")


class ViewServerError(TdeError):
    """The web server could not start (address in use, bad host, no page file)."""


class ViewServer:
    """Serve ``state`` on ``host:port`` (port 0: a free one; :attr:`url` says which)."""

    def __init__(self, state: ViewerState, host: str, port: int, *,
                 min_interval_s: float = 0.1) -> None:
        try:
            page = PAGE.read_bytes()
        except OSError as e:
            raise ViewServerError(f"the viewer's page {PAGE}: {e.strerror or e}") from None
        self.state = state
        self.closing = threading.Event()
        handler = _handler(state, page, self.closing, min_interval_s)
        try:
            self.httpd = ThreadingHTTPServer((host, port), handler)
        except (OSError, OverflowError) as e:
            raise ViewServerError(f"--http {host}:{port}: cannot listen: "
                                  f"{getattr(e, 'strerror', None) or e}") from None
        self.httpd.daemon_threads = True
        bound_host, bound_port = self.httpd.server_address[:2]
        shown = host if host not in ("", "0.0.0.0", "::") else "127.0.0.1"
        self.url = f"http://{_bracket(shown)}:{bound_port}/"
        self.address = (str(bound_host), int(bound_port))
        self.thread = threading.Thread(target=self.httpd.serve_forever, name="view-http",
                                       daemon=True)
        self.thread.start()

    def close(self) -> None:
        """End the event streams, stop serving, close the socket."""
        self.closing.set()
        self.httpd.shutdown()
        self.httpd.server_close()
        self.thread.join(5)


def _bracket(host: str) -> str:
    return f"[{host}]" if ":" in host else host


def _handler(state: ViewerState, page: bytes, closing: threading.Event,
             min_interval_s: float) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        server_version = "tde-view"

        def do_GET(self) -> None:
            path = self.path.split("?", 1)[0]
            try:
                if path in ("/", "/index.html"):
                    self._send(page, "text/html; charset=utf-8")
                elif path == "/state":
                    self._json(state.snapshot())
                elif path == "/maps":
                    self._json(state.maps())
                elif path == "/events":
                    self._stream()
                elif path == "/favicon.ico":
                    self.send_response(204)
                    self.end_headers()
                else:
                    self.send_error(404, "no such page")
            except (BrokenPipeError, ConnectionResetError, TimeoutError):
                pass  # the browser went away

        def _send(self, body: bytes, kind: str) -> None:
            self.send_response(200)
            self.send_header("Content-Type", kind)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(body)

        def _json(self, obj: Any) -> None:
            self._send(json.dumps(obj, allow_nan=False).encode(), "application/json")

        def _stream(self) -> None:
            self.send_response(200)
            self.send_header("Content-Type", "text/event-stream")
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            stream_states(self.wfile, state, closing, min_interval_s)

        def log_message(self, format: str, *args: Any) -> None:
            log.debug("view: http %s", format % args)

    return Handler


def stream_states(out: Any, state: ViewerState, closing: threading.Event,
                  min_interval_s: float) -> None:
    """Write one ``state`` event per change of ``state`` to ``out`` (at most every
    ``min_interval_s``), a comment line after ``KEEPALIVE_S`` of quiet, until ``closing``."""
    version, quiet = -1, 0.0
    while not closing.is_set():
        now = state.wait_change(version, 1.0)  # woken within 1 s to see closing
        if closing.is_set():
            break
        if now != version:
            version, quiet = now, 0.0
            data = json.dumps(state.snapshot(), allow_nan=False)
            out.write(f"event: state\ndata: {data}\n\n".encode())
            out.flush()
            closing.wait(min_interval_s)
            continue
        quiet += 1.0
        if quiet >= KEEPALIVE_S:
            quiet = 0.0
            out.write(b": keep-alive\n\n")
            out.flush()

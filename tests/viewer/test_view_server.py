"""The viewer's web server and command line without a mission: the routes, the event
stream, --http parsing, and a port already taken (status 2 through start_viewer)."""

from __future__ import annotations

import argparse
import json
import socket
import urllib.error
import urllib.request

import pytest

from common.view_messages import EndView, encode_view
from sim.viewer.cli import http_address
from sim.viewer.process import ViewerProcessError, start_viewer
from sim.viewer.server import ViewServer
from sim.viewer.state import ViewerState


def get(url: str) -> tuple[int, str, bytes]:
    with urllib.request.urlopen(url, timeout=10) as r:
        return r.status, r.headers["Content-Type"], r.read()


def test_the_routes_and_the_event_stream() -> None:
    state = ViewerState()
    server = ViewServer(state, "127.0.0.1", 0)
    try:
        assert server.url == f"http://127.0.0.1:{server.address[1]}/"
        status, kind, body = get(server.url)
        assert status == 200 and kind.startswith("text/html") and b"<canvas" in body
        assert b"http://" not in body and b"https://" not in body  # nothing from elsewhere
        assert json.loads(get(server.url + "state")[2])["status"]["phase"] == "waiting"
        assert json.loads(get(server.url + "maps")[2])["xhat"] is None
        with pytest.raises(urllib.error.HTTPError) as e:
            get(server.url + "nope")
        assert e.value.code == 404
        with urllib.request.urlopen(server.url + "events", timeout=10) as stream:
            assert stream.headers["Content-Type"] == "text/event-stream"
            assert stream.readline() == b"event: state\n"
            first = json.loads(stream.readline().removeprefix(b"data: "))
            assert first["status"]["phase"] == "waiting"
            stream.readline()
            state.on_message("v", encode_view(EndView(5, 2.5, 40, True, False)))
            assert stream.readline() == b"event: state\n"
            later = json.loads(stream.readline().removeprefix(b"data: "))
            assert later["status"]["end"]["steps"] == 5
    finally:
        server.close()


@pytest.mark.parametrize(("text", "want"), [
    ("127.0.0.1:0", ("127.0.0.1", 0)), ("0.0.0.0:8765", ("0.0.0.0", 8765)),
    ("[::1]:8080", ("::1", 8080)), ("localhost:65535", ("localhost", 65535))])
def test_http_addresses(text, want) -> None:
    assert http_address(text) == want


@pytest.mark.parametrize("text", ["8765", ":8765", "host:", "host:65536", "host:8o", "h:٣"])
def test_bad_http_addresses_are_refused(text) -> None:
    with pytest.raises(argparse.ArgumentTypeError):
        http_address(text)


@pytest.mark.zenoh
def test_a_taken_http_port_is_a_clear_error(tmp_path) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with open(tmp_path / "view.log", "wb") as log, pytest.raises(ViewerProcessError) as e:
            start_viewer(["tcp/127.0.0.1:9"], http=f"127.0.0.1:{port}", stderr=log)
    assert "status 2" in str(e.value)
    assert f"--http 127.0.0.1:{port}: cannot listen" in (tmp_path / "view.log").read_text()

"""``tde launch --view``: the page is served while the mission runs, follows its rounds, and
stops with the launch; ``--view`` with ``--netns`` is refused before anything starts."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from tests.runtime.launch_helpers import PACED_LINK, ROOT

pytestmark = [pytest.mark.zenoh, pytest.mark.system, pytest.mark.slow]


def _state(url: str) -> dict:
    with urllib.request.urlopen(url + "state", timeout=10) as r:
        return json.load(r)


@pytest.mark.timeout(240)
def test_launch_view_serves_the_running_mission_and_stops_with_it(tmp_path: Path) -> None:
    cfg = tmp_path / "m.toml"
    cfg.write_text("[mission]\nsensors = 1\n[params]\nT = 8\n" + PACED_LINK)
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1"}
    p = subprocess.Popen([sys.executable, "-m", "deploy.main", "launch", "--config", str(cfg),
                          "--view", "127.0.0.1:0", "--out", str(out), "--json"], cwd=ROOT,
                         env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    urls: list[str] = []
    err_lines: list[str] = []

    def read_err() -> None:
        assert p.stderr is not None
        for line in p.stderr:
            err_lines.append(line)
            m = re.search(r"view: open (http://\S+)", line)
            if m:
                urls.append(m.group(1))

    reader = threading.Thread(target=read_err, daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 120
        while not urls and time.monotonic() < deadline and p.poll() is None:
            time.sleep(0.05)
        assert urls, "".join(err_lines)[-3000:]
        url = urls[0]
        seen: set[int] = set()
        while p.poll() is None and time.monotonic() < deadline:
            try:
                s = _state(url)
            except (urllib.error.URLError, ConnectionError):
                break  # the launch is ending: its viewer went with it
            if s["status"]["t"] is not None:
                seen.add(s["status"]["t"])
            time.sleep(0.1)
        stdout, _ = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    reader.join(5)
    assert p.returncode == 0, "".join(err_lines)[-3000:]
    summary = json.loads(stdout)
    # the page followed the mission: several rounds, none past the Actor's last one
    assert len(seen) >= 2, seen
    assert max(seen) <= summary["steps"] - 1
    # and it stopped with the launch: nothing serves the page any more
    with pytest.raises((urllib.error.URLError, ConnectionError)):
        _state(url)
    assert (out / "logs" / "view.log").exists()


def test_launch_view_with_netns_is_refused_first(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-m", "deploy.main", "launch", "--sensors", "1",
                        "--view", "--netns", "--out", str(tmp_path / "o")], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "--view does not work with --netns" in r.stderr
    assert not (tmp_path / "o").exists()

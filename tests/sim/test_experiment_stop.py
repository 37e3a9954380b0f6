"""``tde experiment`` stopped and continued: SIGTERM as Ctrl-C, ``--resume DIR``."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

BOSTON_START, BOSTON_GOAL = "4,6", "28,30"


def experiment_argv(boston_path: Path, out: Path, sims: int = 40) -> list[str]:
    return ["experiment", "scenario2", "--sims", str(sims), "--workers", "2", "--map",
            str(boston_path), "--map-size", "32", "--start", BOSTON_START, "--goal",
            BOSTON_GOAL, "--set", "T=6", "--out", str(out)]


def start_and_wait_for_runs(argv: list[str], partial: Path, runs: int) -> subprocess.Popen:
    """Start ``tde`` with ``argv``; return once ``partial`` holds ``runs`` rows."""
    proc = subprocess.Popen([sys.executable, "-m", "deploy.main", *argv],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (
            partial.exists() and len(partial.read_text().splitlines()) >= 1 + runs):
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.1)
    return proc


def test_sigterm_stops_like_ctrl_c_keeps_runs_and_config_leaves_no_process(
        tmp_path, boston_path) -> None:
    out = tmp_path / "o"
    partial = out / "runs.partial.csv"
    proc = start_and_wait_for_runs(experiment_argv(boston_path, out), partial, 1)
    children = psutil.Process(proc.pid).children(recursive=True)
    assert children, "the pool's workers"
    proc.send_signal(signal.SIGTERM)  # to the experiment alone, as `kill PID` or systemd do
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    said = [line for line in err.splitlines() if line.startswith("interrupted")]
    assert len(said) == 1 and said[0].startswith("interrupted: the "), err
    kept = int(said[0].split("interrupted: the ")[1].split()[0])
    lines = partial.read_text().splitlines()
    assert kept >= 1 and len(lines) == 1 + kept and lines[0].startswith("method,direction,sim")
    assert json.loads((out / "config.json").read_text())["sims"] == 40
    assert not (out / "episodes.csv").exists()
    gone = time.monotonic() + 10
    while any(c.is_running() and c.status() != psutil.STATUS_ZOMBIE for c in children):
        if time.monotonic() > gone:
            pytest.fail(f"still running: {[c.pid for c in children if c.is_running()]}")
        time.sleep(0.1)
    while time.monotonic() < gone:  # the group empties once init has reaped them all
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.1)
    else:
        pytest.fail("a process of the stopped experiment is still in its group")

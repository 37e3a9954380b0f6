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


def small_argv(boston_path: Path, out: Path, *extra: str) -> list[str]:
    return ["experiment", "scenario2", "--sims", "3", "--workers", "1", "--map",
            str(boston_path), "--map-size", "32", "--start", BOSTON_START, "--goal",
            BOSTON_GOAL, "--set", "T=6", "--out", str(out), *extra]


FILES = ("episodes.csv", "summary.json", "table.md", "config.json", "ratios.png")


def test_resume_runs_only_the_missing_runs_and_gives_the_same_files(
        tmp_path, boston_path, monkeypatch, capsys) -> None:
    from deploy.main import main
    from sim import cli

    out = tmp_path / "x"
    assert main(small_argv(boston_path, out)) == 0
    whole = {name: (out / name).read_bytes() for name in FILES}
    out.rename(tmp_path / "whole")
    real_call, calls = cli.PartialRuns.__call__, []

    def interrupted(self, row: dict) -> None:  # Ctrl-C once 4 of the 15 runs are kept
        if len(calls) == 4:
            raise KeyboardInterrupt
        calls.append(row["sim"])
        real_call(self, row)

    monkeypatch.setattr(cli.PartialRuns, "__call__", interrupted)
    assert main(small_argv(boston_path, out)) == 130
    monkeypatch.setattr(cli.PartialRuns, "__call__", real_call)
    assert len((out / "runs.partial.csv").read_text().splitlines()) == 1 + 4
    capsys.readouterr()
    assert main(small_argv(boston_path, out, "--workers", "2", "--resume", str(out))) == 0
    assert "15/15 episode runs" in capsys.readouterr().err
    for name in FILES:
        assert (out / name).read_bytes() == whole[name], name
    assert not (out / "runs.partial.csv").exists()


@pytest.mark.parametrize(("change", "needle"), [
    (["--seed", "1"], "this command's seed differ"),
    (["--set", "T=7"], "this command's params.T differ"),
    (["--pairs", "random"], "this command's --pairs differ"),
])
def test_resume_refuses_another_experiment(tmp_path, boston_path, capsys, change,
                                           needle) -> None:
    from deploy.main import main

    done = tmp_path / "done"  # an ended experiment's config.json, as an interrupted one has it
    assert main(small_argv(boston_path, done)) == 0
    out = tmp_path / "x"
    out.mkdir()
    config = (done / "config.json").read_text()
    (out / "config.json").write_text(config)
    capsys.readouterr()
    assert main([*small_argv(boston_path, out, "--resume", str(out)), *change]) == 2
    err = capsys.readouterr().err
    assert needle in err and "give the interrupted experiment's own command" in err, err
    assert (out / "config.json").read_text() == config  # left as it was
    assert not (out / "episodes.csv").exists()


def test_resume_of_no_experiment_is_refused(tmp_path, boston_path, capsys) -> None:
    from deploy.main import main

    assert main(small_argv(boston_path, tmp_path, "--resume", str(tmp_path / "no"))) == 2
    assert "no such folder" in capsys.readouterr().err
    (tmp_path / "x").mkdir()
    assert main(small_argv(boston_path, tmp_path, "--resume", str(tmp_path / "x"))) == 2
    assert "no config.json there" in capsys.readouterr().err
    assert main(small_argv(boston_path, tmp_path, "--diagnose", "--resume", str(tmp_path))) == 2
    assert "--resume cannot --diagnose" in capsys.readouterr().err

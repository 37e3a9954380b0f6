"""``tde experiment ... --cluster``: the episodes on a Dask cluster (sim/cluster.py).

A real scheduler and workers run as separate processes (``python -m
distributed.cli.dask_scheduler`` / ``dask_worker``, as ``dask scheduler`` / ``dask worker``
would) on free loopback ports. The outputs must be byte for byte those of the local run:
with two workers, after SIGKILLing a worker mid-experiment, and for the link budget. A
worker with another fingerprint is refused (the test-only variable
``sim.cluster.FINGERPRINT_ENV``); an unreachable scheduler fails fast with exit status 2,
and so does one lost mid-experiment, keeping the finished runs, as SIGTERM does.
The experiment is the smallest that gives several tasks: Scenario 2 on Boston at 32 x 32,
2 episodes, 10 episode runs.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from sim import cluster

pytestmark = pytest.mark.system
distributed = pytest.importorskip("distributed")

ROOT = Path(__file__).resolve().parents[2]
BOSTON = ROOT / "docs" / "maps" / "Boston_0_256.map"
EXPERIMENT = ["experiment", "scenario2", "--sims", "2", "--seed", "5", "--map", str(BOSTON),
              "--map-size", "32", "--start", "4,6", "--goal", "28,30", "--set", "T=6"]
LINK_BUDGET = ["experiment", "link-budget", "--sims", "1", "--rates", "4", "--seed", "1",
               "--map", str(BOSTON), "--map-size", "32", "--start", "4,6", "--goal", "28,30",
               "--set", "T=6"]
OUTPUTS = ("episodes.csv", "summary.json", "table.md")


def tde(*args: str, timeout: float = 120, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "deploy.main", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT, **kw)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def scheduler_argv(host: str, port: int) -> list[str]:
    return [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", host,
            "--port", str(port), "--no-dashboard"]


def worker_argv(address: str, name: str, host: str) -> list[str]:
    """One worker process, one thread, no nanny (the process is the worker: SIGKILL kills
    it for good), as docs/deployment.md advises."""
    return [sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1",
            "--no-nanny", "--no-dashboard", "--name", name, "--host", host]


def quiet(env: dict[str, str] | None = None) -> dict:
    return {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "cwd": ROOT,
            "env": {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
                    **(env or {})}}


def wait_workers(address: str, names: set[str], timeout: float = 60) -> dict[str, str]:
    """Wait until workers of these names are connected; their addresses by name."""
    with distributed.Client(address, timeout=10, set_as_default=False) as client:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            info = client.scheduler_info(n_workers=-1)["workers"]
            by_name = {w["name"]: a for a, w in info.items()}
            if names <= set(by_name):
                return {n: by_name[n] for n in names}
            time.sleep(0.1)
    raise AssertionError(f"workers {sorted(names)} did not join {address}")


def stop(proc: subprocess.Popen) -> None:
    with contextlib.suppress(ProcessLookupError):
        proc.terminate()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


class Cluster:
    """A scheduler and named workers on loopback, stopped at the end."""

    def __init__(self) -> None:
        self.address = f"tcp://127.0.0.1:{free_port()}"
        self.procs: dict[str, subprocess.Popen] = {}

    def start_scheduler(self) -> None:
        self.procs["scheduler"] = subprocess.Popen(
            scheduler_argv("127.0.0.1", int(self.address.rsplit(":", 1)[1])), **quiet())

    def add_worker(self, name: str, env: dict[str, str] | None = None) -> subprocess.Popen:
        self.procs[name] = subprocess.Popen(worker_argv(self.address, name, "127.0.0.1"),
                                            **quiet(env))
        return self.procs[name]

    def remove(self, name: str) -> None:
        stop(self.procs.pop(name))

    def close(self) -> None:
        for name in [n for n in self.procs if n != "scheduler"] + ["scheduler"]:
            if name in self.procs:
                self.remove(name)


@pytest.fixture(scope="module")
def dask_cluster() -> Iterator[Cluster]:
    c = Cluster()
    try:
        c.start_scheduler()
        c.add_worker("w1")
        c.add_worker("w2")
        wait_workers(c.address, {"w1", "w2"})
        yield c
    finally:
        c.close()


@pytest.fixture(scope="module")
def local_run(tmp_path_factory) -> Path:
    """The reference: the same experiment on the local process pool (no Dask)."""
    out = tmp_path_factory.mktemp("local")
    res = tde(*EXPERIMENT, "--workers", "1", "--out", str(out))
    assert res.returncode == 0, res.stderr
    return out


def same_outputs(a: Path, b: Path, names=OUTPUTS) -> None:
    for name in names:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


# ------------------------------------------------------------------ no cluster needed
def test_cluster_addresses_are_checked_by_the_parser() -> None:
    import argparse

    assert cluster.cluster_address("tcp://10.0.0.1:8786") == "tcp://10.0.0.1:8786"
    assert cluster.cluster_address("tls://sched.lan:8786") == "tls://sched.lan:8786"
    assert cluster.cluster_address("local:04") == "local:4"
    for bad in ("local:0", "local:x", "10.0.0.1:8786", "tcp://host", "http://h:1"):
        with pytest.raises(argparse.ArgumentTypeError, match="tcp://HOST:PORT"):
            cluster.cluster_address(bad)


def test_the_plain_path_never_imports_dask() -> None:
    code = ("import sys; from deploy.main import build_parser; import sim.cluster, "
            "sim.experiments; build_parser().parse_args(['experiment', 'scenario1']); "
            "assert not {'dask', 'distributed'} & set(sys.modules), 'dask imported'")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, timeout=60)
    assert res.returncode == 0, res.stderr


def test_without_distributed_the_flag_says_what_to_install(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed fails
    with pytest.raises(cluster.ClusterError, match=r"pip install 'tde\[cluster\]'"):
        cluster.DaskExecutor("local:1").__enter__()


def test_an_unreachable_scheduler_fails_fast_naming_it(tmp_path) -> None:
    address = f"tcp://127.0.0.1:{free_port()}"  # nobody listens there
    t0 = time.monotonic()
    res = tde(*EXPERIMENT, "--cluster", address, "--out", str(tmp_path / "o"))
    assert (res.returncode, time.monotonic() - t0 < 15) == (2, True), res.stderr
    assert f"cannot reach the Dask scheduler at {address}" in res.stderr
    assert "Traceback" not in res.stderr
    assert not (tmp_path / "o" / "runs.partial.csv").exists()


# ------------------------------------------------------------------ on a real cluster
def test_two_workers_give_the_local_runs_bytes(dask_cluster, local_run, tmp_path) -> None:
    res = tde(*EXPERIMENT, "--cluster", dask_cluster.address, "--out", str(tmp_path))
    assert res.returncode == 0, res.stderr
    same_outputs(local_run, tmp_path)
    assert not (tmp_path / "runs.partial.csv").exists()


def test_the_link_budget_gives_the_local_runs_bytes(dask_cluster, tmp_path) -> None:
    local = tde(*LINK_BUDGET, "--out", str(tmp_path / "local"))
    remote = tde(*LINK_BUDGET, "--cluster", dask_cluster.address, "--out", str(tmp_path / "c"))
    assert local.returncode == 0 and remote.returncode == 0, local.stderr + remote.stderr
    same_outputs(tmp_path / "local", tmp_path / "c", ("episodes.csv", "rates.csv",
                                                       "summary.json"))


def test_a_killed_workers_episodes_rerun_elsewhere(dask_cluster, local_run, tmp_path) -> None:
    victim = dask_cluster.add_worker("victim")
    addr = wait_workers(dask_cluster.address, {"victim"})["victim"]
    proc = subprocess.Popen([sys.executable, "-m", "deploy.main", *EXPERIMENT, "--cluster",
                             dask_cluster.address, "--out", str(tmp_path)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    partial = tmp_path / "runs.partial.csv"
    killed_busy = False
    with distributed.Client(dask_cluster.address, timeout=10, set_as_default=False) as client:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            busy = client.processing(workers=[addr]).get(addr)
            if busy and partial.exists() and len(partial.read_text().splitlines()) >= 2:
                victim.send_signal(signal.SIGKILL)  # mid-task: a run finished, it has more
                killed_busy = True
                break
            time.sleep(0.05)
    _, err = proc.communicate(timeout=120)
    dask_cluster.procs.pop("victim").wait(timeout=10)
    assert killed_busy, "the victim never held a task while the experiment ran"
    assert proc.returncode == 0, err
    same_outputs(local_run, tmp_path)


def start_until_a_run_is_kept(address: str, out):
    """Start the experiment on the cluster; return once its first run is in the partial
    file (or after 60 s): (the process, the partial file)."""
    proc = subprocess.Popen([sys.executable, "-m", "deploy.main", *EXPERIMENT, "--cluster",
                             address, "--out", str(out)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    partial = out / "runs.partial.csv"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (
            partial.exists() and len(partial.read_text().splitlines()) >= 2):
        time.sleep(0.05)
    return proc, partial


def test_sigterm_cancels_and_keeps_the_finished_runs(dask_cluster, tmp_path) -> None:
    proc, partial = start_until_a_run_is_kept(dask_cluster.address, tmp_path)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    kept = int(err.split("interrupted: the ")[1].split()[0])
    assert kept >= 1 and len(partial.read_text().splitlines()) == 1 + kept
    assert not (tmp_path / "episodes.csv").exists()
    with distributed.Client(dask_cluster.address, timeout=10, set_as_default=False) as client:
        deadline = time.monotonic() + 10  # the cancelled runs leave the scheduler
        while client.processing() and any(client.processing().values()):
            assert time.monotonic() < deadline, client.processing()
            time.sleep(0.1)


def test_a_worker_of_another_version_is_refused(dask_cluster, tmp_path) -> None:
    dask_cluster.add_worker("impostor", env={cluster.FINGERPRINT_ENV: "tde-src=0ther"})
    try:
        addr = wait_workers(dask_cluster.address, {"impostor"})["impostor"]
        res = tde(*EXPERIMENT, "--cluster", dask_cluster.address, "--out", str(tmp_path))
    finally:
        dask_cluster.remove("impostor")
    assert res.returncode == 2, res.stderr
    assert "refusing the cluster" in res.stderr and addr in res.stderr
    assert "tde-src=0ther" in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "episodes.csv").exists()


def test_a_lost_scheduler_stops_the_run_keeping_the_finished_ones(tmp_path) -> None:
    own = Cluster()  # its own: this test kills the scheduler
    try:
        own.start_scheduler()
        own.add_worker("w1")
        wait_workers(own.address, {"w1"})
        proc, partial = start_until_a_run_is_kept(own.address, tmp_path)
        own.procs["scheduler"].send_signal(signal.SIGKILL)
        _, err = proc.communicate(timeout=60)
    finally:
        own.close()
    assert proc.returncode == 2, err
    assert f"lost the Dask scheduler at {own.address}" in err and "Traceback" not in err
    kept = int(err.split("interrupted: the ")[1].split()[0])
    assert kept >= 1 and len(partial.read_text().splitlines()) == 1 + kept
    assert not (tmp_path / "episodes.csv").exists()

"""Episode runs on a Dask cluster: ``tde experiment ... --cluster tcp://HOST:8786|local:N``.

:class:`DaskExecutor` is the experiments' executor (:func:`sim.experiments.run_scenario`,
:func:`sim.link_budget.run_link_budget`): what every task shares (the map, the parameters,
the codebook) goes to the workers once (``client.scatter(..., broadcast=True)``); one task
is one episode run; results are taken as they complete (``as_completed``) and put back in
task order by the caller, so the outputs are those of the local run whatever the workers
and the order they finish in. A worker that dies is replaced by Dask (its episodes rerun
elsewhere; ``distributed.scheduler.allowed-failures`` deaths per task at most); a worker
whose :func:`fingerprint` differs from this process's is refused before anything is
submitted, and every result carries its worker's fingerprint, so that one joining later is
refused too. Ctrl-C and SIGTERM cancel what is pending (the finished runs are kept by the
caller). Dask's ``distributed`` is an optional extra (``pip install 'tde[cluster]'``),
imported only here and only when ``--cluster`` is given. Deployment: docs/deployment.md,
"Experiments on a Dask cluster".
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import hashlib
import logging
import os
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from common.errors import TdeError

#: The packages whose source files the fingerprint hashes.
PACKAGES = ("actor", "bench", "common", "deploy", "sensor", "sim")
#: The libraries whose versions the fingerprint names (the numbers come from them).
LIBRARIES = ("numpy", "scipy", "clarabel")
#: TEST ONLY: a worker started with this variable reports its value as its fingerprint, so
#: that the tests can make a worker "of another tde version" (tests/sim/test_cluster*.py).
FINGERPRINT_ENV = "TDE_CLUSTER_FINGERPRINT"
#: How long connecting to the scheduler may take before the command fails, in seconds.
CONNECT_TIMEOUT_S = 3.0
#: How long to wait for the scheduler's first worker, in seconds.
WORKER_WAIT_S = 60.0
#: Automatic reruns of a task that raised (a worker's death is Dask's allowed-failures).
RETRIES = 2

class ClusterError(TdeError):
    """The cluster cannot be used, or was lost: one line, exit status 2 (no traceback)."""


_ADDRESS_RE = re.compile(r"(tcp|tls)://[^\s:/]+:\d{1,5}")


def cluster_address(text: str) -> str:
    """argparse type of ``--cluster``: ``tcp://HOST:PORT``, ``tls://HOST:PORT`` or
    ``local:N`` (a local Dask cluster of N worker processes)."""
    if text.startswith("local:"):
        n = text.removeprefix("local:")
        if n.isdigit() and int(n) >= 1:
            return f"local:{int(n)}"
    elif _ADDRESS_RE.fullmatch(text):
        return text
    raise argparse.ArgumentTypeError(
        f"expected tcp://HOST:PORT (a Dask scheduler) or local:N (N >= 1 local workers), "
        f"got {text!r}")


@functools.cache
def _source_hash() -> str:
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for pkg in PACKAGES:
        for f in sorted((root / pkg).rglob("*.py")):
            h.update(f.relative_to(root).as_posix().encode() + b"\0")
            h.update(f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def fingerprint() -> str:
    """What must be equal on every worker for byte-identical results: a hash of the tde
    source files, the Python version and the numeric libraries' versions. The variable
    :data:`FINGERPRINT_ENV` overrides it (test only)."""
    return os.environ.get(FINGERPRINT_ENV) or _fingerprint()


@functools.cache
def _fingerprint() -> str:
    from importlib.metadata import version

    libs = " ".join(f"{lib}={version(lib)}" for lib in LIBRARIES)
    return (f"tde-src={_source_hash()} python={sys.version_info[0]}.{sys.version_info[1]} "
            f"{libs}")


def run_remote(fn: Callable[[Any, Any], Any], shared: Any, task: Any) -> tuple[str, Any]:
    """One task on a worker: ``fn(shared, task)`` and the worker's fingerprint."""
    return fingerprint(), fn(shared, task)


def executor_for(address: str | None) -> contextlib.AbstractContextManager:
    """The executor of ``--cluster ADDRESS`` as a context manager; ``None``: none (the
    local process pool, as without the flag)."""
    return contextlib.nullcontext(None) if address is None else DaskExecutor(address)


class DaskExecutor:
    """Runs tasks on a Dask cluster; ``executor(fn, tasks, shared, on_result)`` calls
    ``on_result(index, fn(shared, tasks[index]))`` as each completes."""

    def __init__(self, address: str, *, timeout_s: float = CONNECT_TIMEOUT_S,
                 retries: int = RETRIES) -> None:
        self.address, self.timeout_s, self.retries = address, timeout_s, retries
        self.client: Any = None
        self._cluster: Any = None
        self._stack = contextlib.ExitStack()
        self.fingerprint = fingerprint()

    def __enter__(self) -> DaskExecutor:
        try:
            from sim.experiments import sigterm_interrupts

            # SIGTERM stops the run as Ctrl-C: pending tasks cancelled, finished runs kept
            self._stack.enter_context(sigterm_interrupts(once=False))
            self._connect()
            self._check_workers()
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        with contextlib.suppress(Exception):
            if self.client is not None:
                self.client.close(timeout=self.timeout_s)
            if self._cluster is not None:
                self._cluster.close(timeout=self.timeout_s)
        self._stack.close()

    def _connect(self) -> None:
        try:
            import distributed
        except ImportError:
            raise ClusterError("--cluster needs Dask's distributed: pip install 'tde[cluster]'"
                               ) from None
        # no connection-retry noise: what matters ends the command as one line
        for name in ["distributed", *logging.root.manager.loggerDict]:
            if name.split(".")[0] == "distributed":
                logging.getLogger(name).setLevel(logging.CRITICAL)
        if self.address.startswith("local:"):
            n = int(self.address.removeprefix("local:"))
            self._cluster = distributed.LocalCluster(
                n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                silence_logs=logging.ERROR)
        else:
            self._probe()
        try:
            self.client = distributed.Client(self._cluster or self.address,
                                             timeout=self.timeout_s, set_as_default=False)
        except Exception as e:  # a port that answers, but not as a Dask scheduler
            raise ClusterError(f"cannot connect to the Dask scheduler at {self.address} "
                               f"within {self.timeout_s:g} s: {_first_line(e)}") from None

    def _probe(self) -> None:
        """A TCP connection to the scheduler's port first: a refused or unreachable address
        fails at once (Dask would retry it until its timeout)."""
        import socket

        host, port = self.address.split("://", 1)[1].rsplit(":", 1)
        try:
            socket.create_connection((host, int(port)), timeout=self.timeout_s).close()
        except OSError as e:
            raise ClusterError(f"cannot reach the Dask scheduler at {self.address}: "
                               f"{e.strerror or type(e).__name__} (is `dask scheduler` "
                               "running there, and the port open?)") from None

    def _check_workers(self) -> None:
        """At least one worker, and every worker's fingerprint equal to this process's."""
        try:
            self.client.wait_for_workers(1, timeout=WORKER_WAIT_S)
        except TimeoutError:
            raise ClusterError(f"the Dask scheduler at {self.address} has no worker after "
                               f"{WORKER_WAIT_S:g} s: start one (docs/deployment.md)"
                               ) from None
        self._refuse(self.client.run(fingerprint))

    def _refuse(self, prints: dict[str, str]) -> None:
        bad = {w: fp for w, fp in sorted(prints.items()) if fp != self.fingerprint}
        if bad:
            lines = "; ".join(f"{w} has {fp!r}" for w, fp in bad.items())
            raise ClusterError(
                f"refusing the cluster at {self.address}: {len(bad)} of {len(prints)} "
                f"workers run another tde or numeric library version (here {self.fingerprint!r}"
                f"; {lines}): install the same tde, numpy, scipy and clarabel on every worker")

    def __call__(self, fn: Callable[[Any, Any], Any], tasks: Sequence[Any], shared: Any,
                 on_result: Callable[[int, Any], None]) -> None:
        from concurrent.futures import CancelledError

        from distributed import KilledWorker, as_completed

        client = self.client
        handle = client.scatter(shared, broadcast=True, hash=False)
        futures = {client.submit(run_remote, fn, handle, task, pure=False,
                                 retries=self.retries): k for k, task in enumerate(tasks)}
        try:
            for fut in as_completed(futures, loop=client.loop):
                try:
                    worker_print, result = fut.result()
                except KilledWorker as e:
                    raise ClusterError(f"episode run {futures[fut]} killed every worker "
                                       f"that ran it ({_first_line(e)})") from None
                except CancelledError as e:  # the scheduler is gone
                    raise ClusterError(f"lost the Dask scheduler at {self.address} "
                                       f"({_first_line(e)})") from None
                if worker_print != self.fingerprint:
                    self._refuse({"a worker that joined later": worker_print})
                on_result(futures[fut], result)
        finally:
            with contextlib.suppress(Exception):
                client.cancel(list(futures), force=True)


def _first_line(e: BaseException) -> str:
    return (str(e).strip().splitlines() or [type(e).__name__])[0]

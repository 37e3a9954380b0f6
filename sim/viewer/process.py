"""Start ``tde view`` as a child process: :func:`start_viewer` returns its URL and process.

For ``tde launch --view`` / ``tde demo --view`` and tests: the child runs ``python -m
sim.viewer.cli`` with the launcher's environment conventions (``PYTHONPATH`` with this
repository, unbuffered output, one BLAS thread, its own session, SIGTERM when this
process dies: :func:`sim.parent_death.die_with_parent`, plus ``--exit-with-parent``),
serves on a free port by default and is waited for until it prints ``view: open URL``.
"""

from __future__ import annotations

import os
import select
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from common.errors import TdeError
from sim.parent_death import die_with_parent

ROOT = Path(__file__).resolve().parents[2]
OPEN_PREFIX = b"view: open "
THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


class ViewerProcessError(TdeError, RuntimeError):
    """``tde view`` exited or said nothing before its ``view: open`` line."""


@dataclass
class ViewerProcess:
    """A running ``tde view``: its page's ``url`` and its ``process`` (stop with :meth:`stop`,
    or use as a context manager)."""

    url: str
    process: subprocess.Popen[bytes]

    def stop(self, timeout: float = 5.0) -> int:
        """SIGTERM, wait up to ``timeout`` s, then SIGKILL; the exit status."""
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout)
        if self.process.stdout is not None:
            self.process.stdout.close()
        return int(self.process.returncode)

    def __enter__(self) -> ViewerProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def start_viewer(connect: Sequence[str] = (), *, http: str = "127.0.0.1:0",
                 config: str | Path | None = None, zenoh_config: str | Path | None = None,
                 extra_args: Sequence[str] = (), stderr: IO[Any] | int | None = None,
                 ready_timeout: float = 30.0, python: str = sys.executable) -> ViewerProcess:
    """Start ``tde view --connect EP ... --http HOST:PORT`` and wait for its URL.

    ``connect``: the Actor's endpoints (``tcp/127.0.0.1:PORT``); ``config``: the mission
    file (the true map); ``extra_args``: further ``tde view`` flags; ``stderr``: where its
    log goes (default: inherited). Call from the thread that outlives the child (the main
    one: the parent-death signal follows the starting thread). Raises
    :class:`ViewerProcessError` if it exits or says nothing within ``ready_timeout`` s."""
    cmd = [python, "-m", "sim.viewer.cli", "--http", http, "--exit-with-parent"]
    for endpoint in connect:
        cmd += ["--connect", endpoint]
    if config is not None:
        cmd += ["--config", str(config)]
    if zenoh_config is not None:
        cmd += ["--zenoh-config", str(zenoh_config)]
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    env.setdefault("PYTHONUNBUFFERED", "1")
    for var in THREAD_VARS:
        env.setdefault(var, "1")
    proc = subprocess.Popen([*cmd, *extra_args], stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=stderr, env=env, cwd=ROOT,
                            start_new_session=True, preexec_fn=die_with_parent())
    try:
        url = _read_url(proc, ready_timeout)
    except BaseException:
        ViewerProcess("", proc).stop(timeout=2.0)
        raise
    return ViewerProcess(url=url, process=proc)


def _read_url(proc: subprocess.Popen[bytes], timeout: float) -> str:
    """The URL of the child's ``view: open URL`` line (raw reads: select sees every byte)."""
    assert proc.stdout is not None
    fd, buf = proc.stdout.fileno(), b""
    deadline = time.monotonic() + timeout
    while True:
        for line in buf.split(b"\n")[:-1]:
            if line.startswith(OPEN_PREFIX):
                return line[len(OPEN_PREFIX):].decode("ascii", "replace").strip()
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise ViewerProcessError(f"tde view said no 'view: open' line within {timeout:g} s")
        ready, _, _ = select.select([fd], [], [], remaining)
        if not ready:
            continue
        chunk = os.read(fd, 4096)
        if not chunk:
            code = proc.wait(timeout=5)
            raise ViewerProcessError(f"tde view exited with status {code} before serving")
        buf += chunk

"""Start ``tde view`` as a child process: :func:`start_viewer` returns its URL and process.

For ``tde launch --view`` / ``tde demo --view`` and tests: the child runs ``python -m
sim.viewer.cli`` with the launcher's environment conventions (``PYTHONPATH`` with this
repository, unbuffered output, one BLAS thread, its own session, SIGTERM when this
process dies: :func:`sim.parent_death.die_with_parent`, plus ``--exit-with-parent``),
serves on a free port by default and is waited for until it prints ``view: open URL``.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from common.errors import TdeError
from sim.parent_death import die_with_parent, read_line_with, stop_child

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
        return stop_child(self.process, timeout)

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
    """The URL of the child's ``view: open URL`` line."""
    line, code = read_line_with(proc, OPEN_PREFIX, timeout)
    if line is not None:
        return line[len(OPEN_PREFIX):].decode("ascii", "replace").strip()
    if code is not None:
        raise ViewerProcessError(f"tde view exited with status {code} before serving")
    raise ViewerProcessError(f"tde view said no 'view: open' line within {timeout:g} s")

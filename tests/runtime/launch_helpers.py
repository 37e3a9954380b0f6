"""Helpers for the runtime's process tests: real Actor, Sensor and ``tde launch`` processes.

Used by tests/runtime/test_launch_processes.py and tests/faults/ (imported as
``tests.runtime.launch_helpers``). Every process is started in its own
session, its stdout lines collected, and killed by ``cleanup()`` if still alive.
"""

from __future__ import annotations

import contextlib
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def sigint_default() -> None:
    """``preexec_fn``: SIGINT back to its default in the child. A shell ignores SIGINT in
    what it starts in the background (``nohup make test &``), the child inherits that, and
    Python then installs no KeyboardInterrupt handler: Ctrl-C tests would send it in vain."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


class Proc:
    """A runtime process whose stdout lines are collected; killed on cleanup if still alive."""

    def __init__(self, argv: list[str], log: Path, *, module: str = "sim.runtime_cli"):
        self.log = log
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        with open(log, "ab") as f:
            self.p = subprocess.Popen([sys.executable, "-m", module, *argv], cwd=ROOT, env=env,
                                      stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=f,
                                      start_new_session=True, preexec_fn=sigint_default)
        self.lines: queue.Queue = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.p.stdout is not None
        for raw in self.p.stdout:
            self.lines.put(raw.decode(errors="replace").rstrip("\n"))

    def wait_line(self, pred, timeout: float = 60.0) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                if self.p.poll() is not None and self.lines.empty():
                    break
                continue
            self.seen.append(line)
            if pred(line):
                return line
        raise AssertionError(f"no such line; status {self.p.poll()}; log:\n"
                             + self.log.read_text()[-3000:])

    def latest_round(self) -> int:
        """The highest ROUND number printed so far (reads what is queued, waits for nothing)."""
        with contextlib.suppress(queue.Empty):
            while True:
                self.seen.append(self.lines.get_nowait())
        return max((round_of(line) for line in self.seen), default=-1)

    def wait(self, timeout: float = 30.0) -> int:
        return self.p.wait(timeout=timeout)

    def kill(self) -> None:
        if self.p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.p.pid, signal.SIGKILL)
            self.p.wait(10)


@contextlib.contextmanager
def cleanup():
    procs: list[Proc] = []
    try:
        yield procs
    finally:
        for pr in procs:
            pr.kill()


def start_actor(procs, tmp_path: Path, mission_args: list[str]) -> tuple[Proc, int]:
    from common.transport.zenoh.endpoints import free_tcp_port

    for _ in range(4):
        port = free_tcp_port()
        a = Proc(["actor", *mission_args, "--listen", f"tcp/127.0.0.1:{port}", "--ready-lines",
                  "--no-baseline", "--out", str(tmp_path / "actor")], tmp_path / "actor.log")
        procs.append(a)
        with contextlib.suppress(AssertionError):
            a.wait_line(lambda line: line.startswith("READY"))
            return a, port
    raise AssertionError("the Actor never became ready")


def start_sensor_proc(procs, tmp_path: Path, mission_args: list[str], sid: int, port: int,
                      tag: str = "") -> Proc:
    s = Proc(["sensor", "--id", str(sid), *mission_args, "--connect", f"tcp/127.0.0.1:{port}",
              "--ready-lines", "--stats", str(tmp_path / f"sensor{sid}{tag}.json")],
             tmp_path / f"sensor{sid}{tag}.log")
    procs.append(s)
    return s


#: A ``[link]`` table that paces the rounds: 400 bit/s (~0.3 s a round once the 1024-bit
#: bucket is spent, payloads ~120 bits), delays up to 5 s accepted, so nothing is dropped.
#: For tests that act while the Sensors still explore, however fast the node logic is.
PACED_LINK = "[link]\nrate_bps = 400\nburst_bits = 1024\nmax_delay_s = 5\n"


def round_of(line: str) -> int:
    return int(line.split()[1]) if line.startswith("ROUND") else -1


def mission_file(tmp_path: Path, text: str) -> list[str]:
    p = tmp_path / "mission.toml"
    p.write_text(text)
    return ["--config", str(p)]



def our_processes(marker: str) -> list[int]:
    """Pids whose command line mentions ``marker`` (this test's own folder)."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if marker in cmd:
            pids.append(int(d.name))
    return pids


def launch(tmp_path: Path, *args: str) -> Proc:
    return Proc(["launch", *args], tmp_path / "launch.log")


def wait_for_round(tmp_path: Path, la: Proc, t: int, timeout: float = 60.0) -> None:
    """Wait until ``tde launch`` (``la``) logged ``launch: round t`` to tmp_path/launch.log.

    Fails once ``timeout`` (s) has passed or the launcher exited first.
    """
    deadline = time.monotonic() + timeout
    while f"launch: round {t} " not in (tmp_path / "launch.log").read_text():
        assert time.monotonic() < deadline and la.p.poll() is None
        time.sleep(0.1)


def descendants(pid: int) -> set[int]:
    """Every live process below ``pid`` (children, grandchildren, ...), from /proc."""
    parent_of: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            with contextlib.suppress(OSError, ValueError, IndexError):
                stat = (d / "stat").read_text()
                parent_of[int(d.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    found, frontier = set(), {pid}
    while frontier:
        frontier = {c for c, p in parent_of.items() if p in frontier} - found
        found |= frontier
    return found


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"

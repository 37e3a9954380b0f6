"""The processes of ``tde launch``: :class:`Launch` starts, follows and stops them.

(With ``--vehicles``) one MAVLink vehicle per Sensor, then the Actor on a free port, then
the Sensors, each its own OS process in its own session that dies with the launcher; a
``prefix`` (``ip netns exec NS`` with ``--netns``) may be put before each command. The
command itself (flags, summary, exit status) is :mod:`sim.launch`; ``docs/runtime.md``,
"Commands".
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
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common.errors import TdeError
from sim.parent_death import die_with_parent

ROOT = Path(__file__).resolve().parents[1]
GRACE_S = 10.0
THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


class LaunchError(TdeError):
    """A child could not be started, or the mission did not finish in time."""


@dataclass
class Child:
    """One started process, its role and where its log goes."""

    role: str
    process: subprocess.Popen
    log_path: Path

    @property
    def running(self) -> bool:
        return self.process.poll() is None


@dataclass
class Launch:
    """A mission's processes. ``connect_for(sensor_id, actor_port)`` picks a Sensor's endpoint;
    ``prefix(role)`` is put before a child's command (``ip netns exec NS``); the Actor
    listens on ``actor_host`` (at ``actor_port`` if set, else a free port)."""

    mission_args: list[str]
    workdir: Path
    sensor_ids: list[int]
    vehicles: bool = False
    vehicle_args: Callable[[int], list[str]] | None = None
    connect_for: Callable[[int, int], str] | None = None
    actor_args: list[str] = field(default_factory=list)
    children: list[Child] = field(default_factory=list)
    vehicle_procs: list[Any] = field(default_factory=list)
    lines: queue.Queue = field(default_factory=queue.Queue)  # (child, line; None at its end)
    actor_port: int = 0
    actor_host: str = "127.0.0.1"
    prefix: Callable[[str], list[str]] | None = None
    vehicle_endpoints: dict[int, str] | None = None

    # -- starting --------------------------------------------------------------
    def _spawn(self, role: str, argv: list[str], *, stdout_lines: bool = False) -> Child:
        log_path = self.workdir / "logs" / f"{role}.log"
        log_path.parent.mkdir(parents=True, exist_ok=True)
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
        env.setdefault("PYTHONUNBUFFERED", "1")
        for var in THREAD_VARS:  # several nodes share few cores: no BLAS thread pools
            env.setdefault(var, "1")
        with open(log_path, "ab") as logf:
            proc = subprocess.Popen(
                [*(self.prefix(role) if self.prefix else []), sys.executable, "-m",
                 "sim.runtime_cli", *argv],
                stdin=subprocess.DEVNULL, stdout=subprocess.PIPE if stdout_lines else logf,
                stderr=logf, env=env, start_new_session=True,
                preexec_fn=die_with_parent(),  # SIGTERM when the launcher dies, even SIGKILLed
            )
        child = Child(role, proc, log_path)
        self.children.append(child)
        if stdout_lines:
            threading.Thread(target=self._read_lines, args=(child,), daemon=True,
                             name=f"{role}-stdout").start()
        return child

    def _read_lines(self, child: Child) -> None:
        assert child.process.stdout is not None
        for raw in child.process.stdout:
            self.lines.put((child, raw.decode("utf-8", "replace").rstrip("\n")))
        self.lines.put((child, None))

    def start_vehicles(self, starts: dict[int, tuple[int, int]], shape: tuple[int, int],
                       cfg: Any) -> dict[int, str]:
        """One vehicle per Sensor; returns each Sensor's pymavlink endpoint.

        The vehicles' READY lines are read here, so for each vehicle one INFO line on
        stderr says where a ground station attaches and where the vehicle logs (``tde
        launch`` configures no logging, so the line is written in the log format)."""
        from sim.vehicle.process import start_vehicle

        out = {}
        for sid in self.sensor_ids:
            r, c = starts[sid]
            extra = ["--map-shape", f"{shape[0]},{shape[1]}", "--home-cell", f"{r},{c}",
                     "--cell-size", str(cfg.cell_size_m), "--exit-with-parent"]
            extra += ["--lockstep"] if cfg.lockstep else ["--speedup", str(cfg.speedup)]
            log_path = self.workdir / "logs" / f"vehicle{sid}.log"
            log_path.parent.mkdir(parents=True, exist_ok=True)
            with open(log_path, "ab") as logf:
                vp = start_vehicle(sysid=sid, extra_args=extra, stderr=logf,
                                   with_parent=True)
            self.vehicle_procs.append(vp)
            out[sid] = vp.endpoint
            print(f"launch INFO vehicle for Sensor {sid}: attach a ground station with "
                  f"{vp.endpoint} (vehicle log {log_path})", file=sys.stderr, flush=True)
        return out

    def start_actor(self, attempts: int = 4, ready_timeout: float = 60.0) -> int:
        """Start the Actor on a free port (retried if taken; the set ``actor_port`` again,
        for a restarted Actor); returns the port."""
        from common.transport.zenoh.endpoints import free_tcp_port

        fixed = self.actor_port
        for attempt in range(attempts):
            port = fixed or free_tcp_port()
            child = self._spawn("actor", ["actor", *self.mission_args, "--listen",
                                          f"tcp/{self.actor_host}:{port}", "--ready-lines",
                                          "--exit-with-parent", *self.actor_args],
                                stdout_lines=True)
            if self._wait_ready(child, ready_timeout):
                self.actor_port = port
                return port
            child.process.wait(timeout=GRACE_S)
            self.children.remove(child)
            if "already in use" not in tail(child.log_path):
                raise LaunchError(f"the Actor exited with status {child.process.returncode} "
                                  f"before it was ready:\n{tail(child.log_path)}")
            time.sleep(0.2 * attempt)  # the same port again: let the old one go
        raise LaunchError(f"no free port for the Actor after {attempts} attempts")

    def _wait_ready(self, child: Child, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                who, line = self.lines.get(timeout=0.2)
            except queue.Empty:
                if not child.running:
                    return False
                continue
            if who is child and line is None:
                return False
            if who is child and line and line.startswith("READY"):
                return True
        raise LaunchError(f"the Actor was not ready within {timeout:g} s")

    def start_sensors(self, vehicle_endpoints: dict[int, str] | None = None) -> None:
        self.vehicle_endpoints = vehicle_endpoints
        for sid in self.sensor_ids:
            self.start_sensor(sid)

    def start_sensor(self, sid: int) -> Child:
        """Start Sensor ``sid`` (again, for a restart: the same command and report file)."""
        endpoint = (self.connect_for(sid, self.actor_port) if self.connect_for
                    else f"tcp/{self.actor_host}:{self.actor_port}")
        argv = ["sensor", "--id", str(sid), *self.mission_args, "--connect", endpoint,
                "--exit-with-parent", "--stats",
                str(self.workdir / "sensors" / f"sensor{sid}.json")]
        if self.vehicle_endpoints:
            argv += ["--vehicle", self.vehicle_endpoints[sid]]
        return self._spawn(f"sensor{sid}", argv)

    # -- running ---------------------------------------------------------------
    def actor(self) -> Child:
        """The Actor (the latest one, after a restart)."""
        return self.child("actor")

    def child(self, role: str) -> Child:
        """The latest child with ``role``."""
        return next(c for c in reversed(self.children) if c.role == role)

    def wait(self, deadline: float, on_line: Callable[[str], None],
             tick: Callable[[], None] | None = None) -> int:
        """Follow the Actor until it exits (or ``deadline``); then let the Sensors finish.
        ``tick()`` runs about every 0.2 s (timed faults); it may replace the Actor."""
        while True:
            if tick is not None:
                tick()
            if not self.actor().running and self.lines.empty():
                break
            if time.monotonic() > deadline:
                raise LaunchError("the mission did not finish within --timeout")
            try:
                who, line = self.lines.get(timeout=0.2)
            except queue.Empty:
                continue
            if who is self.actor() and line:
                on_line(line)
        actor = self.actor()
        for child in self.children:
            with contextlib.suppress(subprocess.TimeoutExpired):
                child.process.wait(timeout=max(0.1, min(GRACE_S, deadline - time.monotonic())))
        return int(actor.process.returncode)

    def stop(self) -> None:
        """Actor first (it ends the mission for the Sensors), then SIGTERM, then SIGKILL."""
        actor = next((c for c in reversed(self.children) if c.role == "actor"), None)
        if actor is not None and actor.running:
            send_signal(actor, signal.SIGTERM)
            with contextlib.suppress(subprocess.TimeoutExpired):
                actor.process.wait(timeout=GRACE_S)
        for child in self.children:
            if child.running:
                send_signal(child, signal.SIGTERM)
        end = time.monotonic() + GRACE_S / 2
        for child in self.children:
            with contextlib.suppress(subprocess.TimeoutExpired):
                child.process.wait(timeout=max(0.1, end - time.monotonic()))
            if child.running:
                send_signal(child, signal.SIGKILL)
                child.process.wait(timeout=GRACE_S)
            if child.process.stdout is not None:
                child.process.stdout.close()
        for vp in self.vehicle_procs:
            vp.stop()

    def statuses(self) -> dict[str, int | None]:
        """Each role's exit status (the latest process of a restarted role)."""
        return {c.role: c.process.returncode for c in self.children}


def send_signal(child: Child, sig: int) -> None:
    """``sig`` to ``child`` (nothing if it is gone)."""
    with contextlib.suppress(ProcessLookupError):
        child.process.send_signal(sig)


def tail(path: Path, n: int = 15) -> str:
    """The last ``n`` lines of a log file ('' if missing)."""
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return ""

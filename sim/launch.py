"""``tde launch``: the whole mission on this machine, every node its own OS process over Zenoh.

(With ``--vehicles``) one MAVLink vehicle per Sensor, then the Actor on a free loopback
port, then the Sensors; the launcher shows the rounds, merges the Sensors' own reports into
the Actor's summary and prints it. Bounded in time: past ``--timeout``, or on Ctrl-C /
SIGTERM, the Actor is asked to stop first, then every child still running gets SIGTERM
and, after a grace period, SIGKILL; none outlives the launcher. ``docs/runtime.md``,
"Commands".
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import queue
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from common.cli.argtypes import make_out_dir, rounds
from common.errors import TdeError, UserError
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
    """A mission's processes. ``connect_for(sensor_id, actor_port)`` picks a Sensor's endpoint."""

    mission_args: list[str]
    workdir: Path
    sensor_ids: list[int]
    vehicles: bool = False
    vehicle_args: Callable[[int], list[str]] | None = None
    connect_for: Callable[[int, int], str] | None = None
    actor_args: list[str] = field(default_factory=list)
    children: list[Child] = field(default_factory=list)
    vehicle_procs: list[Any] = field(default_factory=list)
    lines: queue.Queue = field(default_factory=queue.Queue)
    actor_port: int = 0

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
                [sys.executable, "-m", "sim.runtime_cli", *argv],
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
            self.lines.put((child.role, raw.decode("utf-8", "replace").rstrip("\n")))
        self.lines.put((child.role, None))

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
        """Start the Actor on a free loopback port (retried if taken); returns the port."""
        from common.transport.zenoh.endpoints import free_tcp_port

        for _ in range(attempts):
            port = free_tcp_port()
            child = self._spawn("actor", ["actor", *self.mission_args, "--listen",
                                          f"tcp/127.0.0.1:{port}", "--ready-lines",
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
        raise LaunchError(f"no free port for the Actor after {attempts} attempts")

    def _wait_ready(self, child: Child, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                role, line = self.lines.get(timeout=0.2)
            except queue.Empty:
                if not child.running:
                    return False
                continue
            if role == child.role and line is None:
                return False
            if role == child.role and line and line.startswith("READY"):
                return True
        raise LaunchError(f"the Actor was not ready within {timeout:g} s")

    def start_sensors(self, vehicle_endpoints: dict[int, str] | None = None) -> None:
        for sid in self.sensor_ids:
            endpoint = (self.connect_for(sid, self.actor_port) if self.connect_for
                        else f"tcp/127.0.0.1:{self.actor_port}")
            argv = ["sensor", "--id", str(sid), *self.mission_args, "--connect", endpoint,
                    "--exit-with-parent", "--stats",
                    str(self.workdir / "sensors" / f"sensor{sid}.json")]
            if vehicle_endpoints:
                argv += ["--vehicle", vehicle_endpoints[sid]]
            self._spawn(f"sensor{sid}", argv)

    # -- running ---------------------------------------------------------------
    def actor(self) -> Child:
        return next(c for c in self.children if c.role == "actor")

    def wait(self, deadline: float, on_line: Callable[[str], None]) -> int:
        """Follow the Actor until it exits (or ``deadline``); then let the Sensors finish."""
        actor = self.actor()
        while actor.running:
            if time.monotonic() > deadline:
                raise LaunchError("the mission did not finish within --timeout")
            try:
                role, line = self.lines.get(timeout=0.2)
            except queue.Empty:
                continue
            if role == "actor" and line:
                on_line(line)
        for child in self.children:
            with contextlib.suppress(subprocess.TimeoutExpired):
                child.process.wait(timeout=max(0.1, min(GRACE_S, deadline - time.monotonic())))
        return int(actor.process.returncode)

    def stop(self) -> None:
        """Actor first (it ends the mission for the Sensors), then SIGTERM, then SIGKILL."""
        actor = next((c for c in self.children if c.role == "actor"), None)
        if actor is not None and actor.running:
            _signal(actor, signal.SIGTERM)
            with contextlib.suppress(subprocess.TimeoutExpired):
                actor.process.wait(timeout=GRACE_S)
        for child in self.children:
            if child.running:
                _signal(child, signal.SIGTERM)
        end = time.monotonic() + GRACE_S / 2
        for child in self.children:
            with contextlib.suppress(subprocess.TimeoutExpired):
                child.process.wait(timeout=max(0.1, end - time.monotonic()))
            if child.running:
                _signal(child, signal.SIGKILL)
                child.process.wait(timeout=GRACE_S)
            if child.process.stdout is not None:
                child.process.stdout.close()
        for vp in self.vehicle_procs:
            vp.stop()

    def statuses(self) -> dict[str, int | None]:
        return {c.role: c.process.returncode for c in self.children}


def _signal(child: Child, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError):
        child.process.send_signal(sig)


def tail(path: Path, n: int = 15) -> str:
    """The last ``n`` lines of a log file ('' if missing)."""
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return ""


# ------------------------------------------------------------------ merging
def merge_sensor_reports(summary: dict[str, Any], workdir: Path, ids: list[int],
                         statuses: dict[str, int | None]) -> dict[str, Any]:
    """Add each Sensor's own report (outcome, link-model counters, Zenoh bytes) to the summary."""
    sensors: dict[str, Any] = {}
    for sid in ids:
        path = workdir / "sensors" / f"sensor{sid}.json"
        entry: dict[str, Any] = {"exit_status": statuses.get(f"sensor{sid}")}
        try:
            rep = json.loads(path.read_text())
        except (OSError, ValueError):
            rep = None
        if rep is not None:
            entry.update(outcome=rep["outcome"], rounds=len(rep["rounds"]),
                         rejected_plans=rep["rejected_plans"], stale_plans=rep["stale_plans"],
                         diagnosis=rep["diagnosis"], wire=rep["wire"],
                         body_bits_total=rep["body_bits_total"],
                         payload_bytes_total=rep["payload_bytes_total"],
                         compute_ms=[1e3 * r["compute_s"] for r in rep["rounds"]],
                         vehicle=rep["vehicle"], thetas_allowed=rep["thetas_allowed"])
            if rep["link"] is not None and str(sid) in summary.get("links", {}):
                summary["links"][str(sid)]["sensor_side"] = rep["link"]
        sensors[str(sid)] = entry
    summary["sensors"] = sensors
    summary["exit_status"] = statuses
    return summary


# ------------------------------------------------------------------ the command
def register(sub: argparse._SubParsersAction) -> None:
    la = sub.add_parser("launch", help="run Actor + Sensors as local processes over Zenoh")
    add_arguments(la)
    la.set_defaults(func=run)


def add_arguments(p: argparse.ArgumentParser) -> None:
    from common.cli.runtime_args import add_mission_arguments

    add_mission_arguments(p)
    p.add_argument("--vehicles", action="store_true",
                   help="one MAVLink vehicle per Sensor (lockstep unless the mission says not)")
    p.add_argument("--out", type=Path, help="folder for summary.json, the figures and the logs")
    p.add_argument("--snapshot", type=rounds, default=[], metavar="T1,T2",
                   help="rounds of the Fig. 7-style snapshots (with --out)")
    p.add_argument("--timeout", type=float, default=1800.0,
                   help="seconds before every process is stopped (default 1800)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--log", type=Path, metavar="FILE",
                   help="the Actor's payload log (tde actor --log): replayed if FILE exists")
    p.add_argument("--record", type=Path, metavar="FILE.mcap",
                   help="the episode as MCAP (tde actor --record; docs/recording.md)")


def run(args: argparse.Namespace) -> int:
    from actor.cli import summary_line
    from common.cli.runtime_args import load_cli_mission, mission_argv

    mission = load_cli_mission(args)  # fail on bad input before starting anything
    if args.vehicles or mission.vehicles.enabled:
        mission.check_vehicles()
    if not args.timeout > 0:  # also refuses nan
        raise UserError("--timeout must be > 0 seconds")
    workdir = args.out or Path(tempfile.mkdtemp(prefix="tde-launch-"))
    make_out_dir(workdir)
    actor_args = ["--out", str(workdir)]
    if args.out:
        actor_args += ["--figures"]
        if args.snapshot:
            actor_args += ["--snapshot", ",".join(map(str, args.snapshot))]
    for flag in ("log", "record"):  # the Actor's files, wherever the children run
        if getattr(args, flag) is not None:
            actor_args += [f"--{flag}", str(getattr(args, flag).resolve())]
    launch = Launch(mission_args=mission_argv(args), workdir=workdir,
                    sensor_ids=mission.sensor_ids, actor_args=actor_args)
    try:
        summary = run_launch(launch, mission, vehicles=args.vehicles or mission.vehicles.enabled,
                             timeout=args.timeout, show=_progress(mission, quiet=False))
        if sys.stderr.isatty():
            sys.stderr.write("\n")
        failed = report_failed_sensors(summary, workdir)
    finally:
        if not args.out:
            shutil.rmtree(workdir, ignore_errors=True)
    if args.json:
        print(json.dumps(summary))
    else:
        print(summary_line(summary))
        if args.out:
            print(f"summary.json, figures and logs in {args.out}/")
    if summary["exit_status"].get("actor") != 0:
        return 3
    return 2 if 2 in failed.values() else 0


def report_failed_sensors(summary: dict[str, Any], workdir: Path) -> dict[int, int]:
    """Say on stderr which Sensors exited with an error, with the end of their logs (read
    before a temporary work folder goes); their exit statuses by id. The Actor runs on
    without them, so the mission itself may end normally."""
    failed = {int(sid): entry["exit_status"] for sid, entry in summary.get("sensors", {}).items()
              if entry.get("exit_status") not in (0, None)}
    for sid, status in sorted(failed.items()):
        sys.stderr.write(f"tde launch: Sensor {sid} exited with status {status}; the end of "
                         f"its log:\n{tail(workdir / 'logs' / f'sensor{sid}.log', 5)}\n")
    return failed


def run_launch(launch: Launch, mission: Any, *, vehicles: bool, timeout: float,
               show: Callable[[str], None]) -> dict[str, Any]:
    """Start everything, follow the Actor, always clean up; the merged summary."""
    deadline = time.monotonic() + timeout
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        endpoints = None
        if vehicles and launch.sensor_ids:
            endpoints = launch.start_vehicles(mission.sensor_starts(), mission.grid.shape,
                                              mission.vehicles)
        launch.start_actor()
        launch.start_sensors(endpoints)
        launch.wait(deadline, show)
    except BaseException as e:
        launch.stop()
        if isinstance(e, LaunchError):
            raise LaunchError(f"{e}\n--- actor log ---\n{tail(launch.workdir / 'logs/actor.log')}"
                              ) from None
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)
    launch.stop()  # only stragglers are left; the Actor has exited
    path = launch.workdir / "summary.json"
    try:
        summary = json.loads(path.read_text())
    except (OSError, ValueError):
        raise LaunchError(f"the Actor wrote no summary (status {launch.statuses()}):\n"
                          f"{tail(launch.workdir / 'logs' / 'actor.log')}") from None
    summary = merge_sensor_reports(summary, launch.workdir, launch.sensor_ids, launch.statuses())
    path.write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _raise_interrupt(*_: object) -> None:
    raise KeyboardInterrupt


def _progress(mission: Any, *, quiet: bool, stream: IO[str] | None = None
              ) -> Callable[[str], None]:
    """Render the Actor's ROUND lines: a live line on a terminal, sparse lines in a log
    (``stream``: standard error as it is at the call, not at import)."""
    stream = stream if stream is not None else sys.stderr
    tty = stream.isatty()
    last_t = mission.params.T
    n = len(mission.sensor_ids)

    def show(line: str) -> None:
        parts = line.split()
        if quiet or len(parts) != 6 or parts[0] != "ROUND":
            return
        t, active, accepted, r, c = (int(x) for x in parts[1:])
        text = (f"launch: round {t} | Sensors {accepted}/{active} of {n}"
                f"{' (exploring)' if t <= last_t and n else ''} | Actor at ({r}, {c})")
        if tty:
            stream.write("\r" + text.ljust(78))
            stream.flush()
        elif t <= last_t or t % 50 == 0:
            stream.write(text + "\n")
            stream.flush()

    return show

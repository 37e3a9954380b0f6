"""``tde launch``: the whole mission on this machine, every node its own OS process over Zenoh.

(With ``--vehicles``) one MAVLink vehicle per Sensor, then the Actor on a free loopback
port, then the Sensors (:mod:`sim.launch_procs`); the launcher shows the rounds, injects
the mission's faults (``[[fault]]``, ``--fault``: :mod:`sim.launch_faults`), merges the
Sensors' own reports and what each fault did into the Actor's summary and prints it.
``--netns`` puts every process in its own network namespace (:mod:`sim.launch_netns`).
Bounded in time: past ``--timeout``, or on Ctrl-C / SIGTERM, the Actor is asked to stop
first, then every child still running gets SIGTERM and, after a grace period, SIGKILL;
none outlives the launcher. ``docs/runtime.md``, "Commands"; ``docs/faults.md``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shutil
import signal
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import IO, Any

from common.cli.argtypes import make_out_dir, rounds
from common.errors import UserError
from sim.launch_procs import GRACE_S, ROOT, Child, Launch, LaunchError, tail

__all__ = ["GRACE_S", "ROOT", "Child", "Launch", "LaunchError", "add_arguments", "register",
           "run", "run_launch", "tail"]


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
    p.add_argument("--fault", action="append", default=[], metavar="KIND:KEY=VALUE,...",
                   help="inject a fault, e.g. kill:sensor=2,round=5,restart_after_s=3 "
                   "(repeatable; the fields of [[fault]], docs/faults.md)")
    p.add_argument("--view", nargs="?", const="127.0.0.1:8765", metavar="HOST:PORT",
                   help="watch the mission live in a browser: a tde view peer serving its "
                   "page on HOST:PORT (default 127.0.0.1:8765; port 0: a free one; "
                   "docs/viewer.md); it stops with the launch")
    p.add_argument("--netns", action="store_true",
                   help="every process in its own network namespace, links shaped by tc "
                   "(root; docs/faults.md)")


def run(args: argparse.Namespace) -> int:
    from actor.cli import summary_line
    from common.cli.runtime_args import load_cli_mission

    mission = load_cli_mission(args)  # fail on bad input before starting anything
    mission = _with_cli_faults(mission, args.fault)
    vehicles = args.vehicles or mission.vehicles.enabled
    if vehicles:
        mission.check_vehicles()
    if not args.timeout > 0:  # also refuses nan
        raise UserError("--timeout must be > 0 seconds")
    if args.netns and args.view is not None:
        raise UserError("--view does not work with --netns: the mission's namespaces have no "
                        "route to this one; run tde view inside the Actor's namespace instead")
    if args.netns:
        from sim.launch_netns import check_netns

        check_netns(mission, list(mission.faults), vehicles)
    workdir = args.out or Path(tempfile.mkdtemp(prefix="tde-launch-"))
    make_out_dir(workdir)
    try:
        launch, log_path = _launch_of(args, mission, workdir)
        summary = _run_mission(args, launch, mission, vehicles, log_path)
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
        if summary.get("faults"):
            from sim.launch_fault_report import faults_block

            print(faults_block(summary["faults"]))
        if args.out:
            print(f"summary.json, figures and logs in {args.out}/")
    if summary["exit_status"].get("actor") != 0:
        return 3
    return 2 if failed else 0


def _with_cli_faults(mission: Any, specs: list[str]) -> Any:
    """The mission's fault table with the ``--fault`` entries after its own."""
    if not specs:
        return mission
    from common.mission import MissionError
    from common.mission.faults import cli_faults

    try:
        return replace(mission, faults=(*mission.faults, *cli_faults(specs)))
    except MissionError:
        raise
    except Exception as e:  # ConfigError of a field checked with the mission
        raise MissionError(f"--fault: {e}") from None


def _launch_of(args: argparse.Namespace, mission: Any, workdir: Path
               ) -> tuple[Launch, Path | None]:
    """The processes' commands: with faults, every child reads the mission written to
    ``workdir/mission.toml`` (the file's and --fault's entries) and the Actor keeps a
    payload log (``--log``, or ``workdir/actor.plog``, started afresh); its path."""
    from common.cli.runtime_args import mission_argv

    actor_args = ["--out", str(workdir)]
    if args.out:
        actor_args += ["--figures"]
        if args.snapshot:
            actor_args += ["--snapshot", ",".join(map(str, args.snapshot))]
    log_path = args.log.resolve() if args.log is not None else None
    mission_flags = argparse.Namespace(**vars(args))
    if mission.faults:
        from sim.launch_faults import child_faults, children_mission

        mission_flags.config = children_mission(args.config, child_faults(
            mission.faults, args.netns), workdir / "mission.toml").resolve()
        if log_path is None:
            log_path = (workdir / "actor.plog").resolve()
            log_path.unlink(missing_ok=True)  # a log of an earlier run would be replayed
    if log_path is not None:
        actor_args += ["--log", str(log_path)]
    if args.record is not None:  # the Actor's files, wherever the children run
        actor_args += ["--record", str(args.record.resolve())]
    return Launch(mission_args=mission_argv(mission_flags), workdir=workdir,
                  sensor_ids=mission.sensor_ids, actor_args=actor_args), log_path


def _run_mission(args: argparse.Namespace, launch: Launch, mission: Any, vehicles: bool,
                 log_path: Path | None) -> dict[str, Any]:
    """Run the launch (inside its namespaces with ``--netns``), faults injected; the summary."""
    from sim.launch_faults import FaultInjector, LocalFaultNet

    show = _progress(mission, quiet=False)
    with contextlib.ExitStack() as stack:
        if args.netns:
            from sim.launch_netns import netns_launch

            net = stack.enter_context(netns_launch(launch, mission))
        else:
            net = LocalFaultNet({f.sensor for f in mission.faults if f.kind == "partition"})
            launch.connect_for = net.connect_for
        stack.callback(net.close)
        injector = FaultInjector(launch, mission.faults, net) if mission.faults else None
        summary = run_launch(launch, mission, vehicles=vehicles, timeout=args.timeout,
                             show=show, injector=injector, view=args.view)
    if injector is not None:
        from sim.launch_fault_report import fault_entries

        names = {i: f"fault #{i + 1}" for i in range(len(mission.faults))} \
            if not args.netns else {}
        summary["faults"] = fault_entries(injector.records, summary, launch.workdir,
                                          log_path, model_names=names)
        (launch.workdir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def report_failed_sensors(summary: dict[str, Any], workdir: Path) -> dict[int, int]:
    """Say on stderr which Sensors exited with an error, with the end of their logs (read
    before a temporary work folder goes); their exit statuses by id. A Sensor a fault
    killed on purpose (``sensors.<id>.killed_by_fault``) is expected, not a failure. The
    Actor runs on without them, so the mission itself may end normally."""
    failed = {int(sid): entry["exit_status"] for sid, entry in summary.get("sensors", {}).items()
              if entry.get("exit_status") not in (0, None)
              and not entry.get("killed_by_fault")}
    for sid, status in sorted(failed.items()):
        sys.stderr.write(f"tde launch: Sensor {sid} exited with status {status}; the end of "
                         f"its log:\n{tail(workdir / 'logs' / f'sensor{sid}.log', 5)}\n")
    return failed


def run_launch(launch: Launch, mission: Any, *, vehicles: bool, timeout: float,
               show: Callable[[str], None], injector: Any = None,
               view: str | None = None) -> dict[str, Any]:
    """Start everything, follow the Actor (``injector``: a
    :class:`sim.launch_faults.FaultInjector` fed its lines; ``view``: the HOST:PORT of a
    ``tde view`` page, started once the Actor listens), always clean up; the merged
    summary."""
    deadline = time.monotonic() + timeout
    viewer = None
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)

    def on_line(line: str) -> None:
        show(line)
        if injector is not None:
            injector.on_line(line)

    try:
        endpoints = None
        if vehicles and launch.sensor_ids:
            endpoints = launch.start_vehicles(mission.sensor_starts(), mission.grid.shape,
                                              mission.vehicles)
        launch.start_actor()
        if view is not None:
            viewer = start_view(launch, view)
        launch.start_sensors(endpoints)
        launch.wait(deadline, on_line, injector.tick if injector is not None else None)
        if injector is not None:
            injector.finish()
    except BaseException as e:
        launch.stop()
        if isinstance(e, LaunchError):
            raise LaunchError(f"{e}\n--- actor log ---\n{tail(launch.workdir / 'logs/actor.log')}"
                              ) from None
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)
        if viewer is not None:
            viewer.stop()
    launch.stop()  # only stragglers are left; the Actor has exited
    path = launch.workdir / "summary.json"
    try:
        summary = json.loads(path.read_text())
    except (OSError, ValueError):
        raise LaunchError(f"the Actor wrote no summary (status {launch.statuses()}):\n"
                          f"{tail(launch.workdir / 'logs' / 'actor.log')}") from None
    summary = merge_sensor_reports(summary, launch.workdir, launch.sensor_ids, launch.statuses())
    if injector is not None:
        for sid, entry in summary["sensors"].items():
            entry["killed_by_fault"] = injector.killed_on_purpose(int(sid))
    path.write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def start_view(launch: Launch, http: str) -> Any:
    """``tde view`` dialling the launch's Actor, serving its page on ``http`` (its log in
    ``logs/view.log``; the mission file the children read gives it the true map); one
    INFO line on stderr says where to open it."""
    from sim.viewer.process import ViewerProcessError, start_viewer

    args = launch.mission_args
    config = args[args.index("--config") + 1] if "--config" in args else None
    log_path = launch.workdir / "logs" / "view.log"
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "ab") as logf:
        try:
            viewer = start_viewer([f"tcp/{launch.actor_host}:{launch.actor_port}"], http=http,
                                  config=config, stderr=logf)
        except ViewerProcessError as e:
            raise LaunchError(f"--view {http}: {e}:\n{tail(log_path)}") from None
    print(f"launch INFO view: open {viewer.url} to watch the mission (tde view, log "
          f"{log_path})", file=sys.stderr, flush=True)
    return viewer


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

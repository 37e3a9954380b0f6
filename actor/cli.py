"""``tde actor``: the Actor of a distributed mission as a Zenoh peer.

Its own OS process with its own Zenoh session in peer mode, reading the mission TOML
(:mod:`common.mission`) with the same overrides as every Sensor; the round loop is
:func:`actor.runtime.run_actor`. Exit status: 0 the mission ended (goal or step cap), 2 bad
input (message on stderr), 3 interrupted. Flags, endpoints and the ``--ready-lines``
protocol: ``docs/runtime.md``, "Commands". Also runnable without the ``tde`` entry point:
``python -m sim.runtime_cli actor ...``.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from common.cli.argtypes import make_out_dir, rounds
from common.cli.lifecycle import install_stop, setup_logging
from common.cli.runtime_args import (
    add_mission_arguments,
    add_zenoh_arguments,
    dialled,
    links_text,
    load_cli_mission,
    open_bus,
    ready_line,
)

log = logging.getLogger("tde.runtime")

#: Rounds between two progress lines (``--progress-every``).
PROGRESS_EVERY = 20


# ------------------------------------------------------------------ tde actor
def run_actor_cmd(args: argparse.Namespace) -> int:
    setup_logging(args, "actor")
    mission = load_cli_mission(args)
    if args.out:
        make_out_dir(args.out)
    if args.record:
        from actor.recording import check_record_path

        check_record_path(args.record)
    plog, recovered, contents = _open_payload_log(args, mission)
    stop = install_stop(args)
    run = _run_on_bus(args, mission, stop, plog, recovered)
    if contents is not None:
        from actor.replay import recovery_summary

        rec = run.summary["runtime"]
        rec["recovery"] = {**(rec["recovery"] or {}), **recovery_summary(contents)}
    if args.out:
        write_actor_outputs(args.out, mission, run, args.snapshot, figures=args.figures)
    if args.record:
        from actor.recording import write_recording

        write_recording(args.record, mission.grid, run.result, run.summary,
                        snapshots=args.snapshot, eps=mission.params.eps)
    ready_line(args, "DONE")
    return _print_summary(args, run.summary)


def _open_payload_log(args: argparse.Namespace, mission: Any) -> tuple[Any, Any, Any]:
    """``--log``: the payload log (fault-wrapped), what it recovered, and its contents;
    all None without the flag."""
    if args.log is None:
        return None, None, None
    from actor.replay import fault_wrapped, open_payload_log

    plog, recovered, contents = open_payload_log(args.log, mission)
    return fault_wrapped(plog, os.environ.get("TDE_FAULT_ACTOR_CRASH")), recovered, contents


def _run_on_bus(args: argparse.Namespace, mission: Any, stop: Any, plog: Any,
                recovered: Any) -> Any:
    """Open the Actor's bus, run the mission on it, and close the bus and ``plog``."""
    from actor.runtime import run_actor

    try:
        bus, framing, endpoints, config = open_bus(args, mission, "actor", "actor")
    except BaseException:
        if plog is not None:
            plog.close()
        raise
    try:
        ready_line(args, "READY actor " + " ".join(endpoints))
        log.info("actor: %s; waiting up to %.1f s for Sensors %s", links_text(config, endpoints),
                 mission.join_timeout_s, ", ".join(map(str, mission.sensor_ids)) or "(none)")
        return run_actor(
            mission,
            bus,
            stop=stop,
            progress=_progress_reporter(args),
            framing=framing,
            record=bool(args.out or args.record),
            baseline=not args.no_baseline,
            payload_log=plog,
            recovered=recovered,
            endpoints=[*endpoints, *dialled(config)],
            view=not getattr(args, "no_view", False),
        )
    finally:
        bus.close()
        if plog is not None:
            plog.close()


def _progress_reporter(args: argparse.Namespace) -> Callable[[dict[str, Any]], None]:
    """The per-round callback: a ``ROUND`` ready line; a log line every ``--progress-every``
    rounds (with ``--verbose``: every active round, and every 50th)."""
    every = max(0, getattr(args, "progress_every", PROGRESS_EVERY))

    def progress(info: dict[str, Any]) -> None:
        r, c = info["actor"]
        t = info["t"]
        ready_line(args, f"ROUND {t} {info['active']} {info['accepted']} {r} {c}")
        verbose = args.verbose and (info["active"] or t % 50 == 0)
        if verbose or (every and t % every == 0):
            inbox = (f"{info['accepted']}/{info['active']} payloads" if info["active"]
                     else "no Sensor active")
            log.info("actor: round %d, %s, actor at (%d, %d)%s", t, inbox, r, c,
                     ", the goal reached" if info.get("at_goal") else "")

    return progress


def _print_summary(args: argparse.Namespace, s: dict[str, Any]) -> int:
    """Print the summary (``--json``: one JSON object; quiet with ``--ready-lines``); the
    exit status: 3 if interrupted, else 0."""
    if args.json:
        print(json.dumps(s), flush=True)
    elif not args.ready_lines:
        print(summary_line(s))
    return 3 if s["runtime"]["interrupted"] else 0


def summary_line(s: dict[str, Any]) -> str:
    """The one-line summary ``tde sim`` prints, plus the runtime's verdicts."""
    rt, v = s["runtime"], s["verdicts"]
    return (
        f"{episode_line(s)} | rounds={rt['rounds_communicated']} "
        f"accepted={v['accepted']} stale={v['stale']} malformed={v['malformed']}"
    )


def episode_line(s: dict[str, Any]) -> str:
    """One episode's summary on one line: the goal, the cost against Uninformed (the
    uninformed cost and ``cost_ratio`` when there is a baseline), the steps and the bits
    (``bits_total``; ``r_bits`` when the summary has it)."""
    base, ratio = s.get("uninformed_cost"), s.get("cost_ratio")
    against = ""
    if base is not None:
        shown = f"{ratio:.3f}" if ratio is not None else "n/a"
        against = f"(uninformed {base:.3f}, cost_ratio={shown}) "
    r_bits = f" r_bits={s['r_bits']:.3f}" if s.get("r_bits") is not None else ""
    return (
        f"{s['method']}: reached_goal={s['reached_goal']} cost={s['cost']:.3f} {against}"
        f"steps={s['steps']} bits_total={s['bits_total']}{r_bits}"
    )


def write_actor_outputs(
    out: Path, mission: Any, run: Any, snapshots: list[int], *, figures: bool
) -> None:
    """summary.json, timing.json and (with ``figures``) the snapshot and decoded-map PNGs."""
    from dataclasses import asdict

    from common.figures import write_episode_outputs

    out.mkdir(parents=True, exist_ok=True)
    (out / "timing.json").write_text(json.dumps([asdict(r) for r in run.timing]) + "\n")
    if figures:
        write_episode_outputs(out, mission.grid, run.result, run.summary, snapshots)
    else:
        (out / "summary.json").write_text(json.dumps(run.summary, indent=2) + "\n")


# ------------------------------------------------------------------ registration
def register(sub: argparse._SubParsersAction) -> None:
    a = sub.add_parser("actor", help="run the Actor as a Zenoh peer")
    add_mission_arguments(a)
    add_zenoh_arguments(a)
    a.add_argument("--out", type=Path, help="folder for summary.json, timing.json (and figures)")
    a.add_argument("--figures", action="store_true", help="also draw the figures into --out")
    a.add_argument(
        "--snapshot",
        type=rounds,
        default=[],
        metavar="T1,T2",
        help="rounds of the Fig. 7-style snapshots (with --figures)",
    )
    a.add_argument(
        "--no-baseline",
        action="store_true",
        help="skip the in-process Uninformed run (uninformed_cost is null)",
    )
    a.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    a.add_argument("--no-view", action="store_true",
                   help="publish no round views on key v (what tde view shows)")
    a.add_argument(
        "--record",
        type=Path,
        metavar="FILE.mcap",
        help="also write the episode as MCAP (tde replay reads it back; docs/recording.md)",
    )
    a.add_argument(
        "--log",
        type=Path,
        metavar="FILE",
        help="append-only payload log; if FILE exists, replay it and resume (crash recovery)",
    )
    a.set_defaults(func=run_actor_cmd)

"""``tde bench round``: the distributed runtime's own cost, Actor + 3 Sensors as processes.

One mission on loopback (``tde launch`` machinery, the default map), each Sensor dialling
the Actor through its own counting TCP relay (:class:`TimedRelay`), so the bytes Zenoh
puts on the wire are measured, not estimated. Reported (:func:`_figures`): the round
overhead in ms, the Zenoh bytes per Sensor message beyond its payload and the
wire-to-payload ratio; measured values: ``docs/runtime.md``, "Benchmark: tde bench round".
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from common.transport.tcp_relay import TcpRelay


class TimedRelay(TcpRelay):
    """A TcpRelay that also keeps (monotonic time, direction, bytes) of every chunk it reads."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.chunks: list[tuple[float, str, int]] = []
        self._chunk_lock = threading.Lock()

    def _count(self, direction: str, n: int) -> None:
        super()._count(direction, n)
        with self._chunk_lock:
            self.chunks.append((time.monotonic(), direction, n))

    def bytes_between(self, direction: str, t0: float, t1: float) -> int:
        with self._chunk_lock:
            return sum(n for t, d, n in self.chunks if d == direction and t0 <= t <= t1)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--sensors", type=int, default=3, help="Sensors (default 3)")
    p.add_argument("--rounds", type=int, default=30,
                   help="communicating rounds, i.e. T + 1 (default 30)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--timeout", type=float, default=600.0, help="seconds (default 600)")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from common.errors import UserError

    if args.rounds < 1 or not 1 <= args.sensors <= 16:
        raise UserError("--rounds must be >= 1 and --sensors in 1..16")
    workdir = Path(tempfile.mkdtemp(prefix="tde-bench-round-"))
    try:
        out = measure(args, workdir)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    if args.json:
        print(json.dumps(out))
    else:
        print(f"round overhead (median of {out['rounds']} rounds, {out['sensors']} Sensors): "
              f"{out['round_overhead_ms_median']:.2f} ms (target <= 5 ms)")
        print(f"Zenoh bytes per Sensor message beyond its payload: "
              f"{out['wire_overhead_bytes_per_message']:.2f} B (target <= 16 B); "
              f"wire/payload = {out['wire_to_payload_ratio']:.3f} "
              f"(mean payload {out['payload_bytes_mean']:.1f} B)")
    return 0


def measure(args: argparse.Namespace, workdir: Path) -> dict[str, Any]:
    from common.cli.runtime_args import mission_argv
    from common.mission import Mission
    from sim.launch import Launch, LaunchError, run_launch

    ns = argparse.Namespace(config=None, seed=args.seed, sensors=args.sensors, method="tde",
                            ell=None, set=[f"T={args.rounds - 1}"])
    mission = Mission().override(seed=args.seed, sensors=args.sensors,
                                 sets=(f"T={args.rounds - 1}",))
    relays: dict[int, TimedRelay] = {}

    def connect_for(sid: int, actor_port: int) -> str:
        relays[sid] = TimedRelay(("127.0.0.1", actor_port)).start()
        return f"tcp/127.0.0.1:{relays[sid].port}"

    launch = Launch(mission_args=mission_argv(ns), workdir=workdir,
                    sensor_ids=mission.sensor_ids, connect_for=connect_for,
                    actor_args=["--out", str(workdir), "--no-baseline"])
    try:
        summary = run_launch(launch, mission, vehicles=False, timeout=args.timeout,
                             show=lambda line: _dot(line))
    finally:
        for r in relays.values():
            r.stop()
    print(file=sys.stderr)
    timing = json.loads((workdir / "timing.json").read_text())
    if len(timing) != args.rounds or summary["runtime"]["deadline_misses"]:
        raise LaunchError(f"bench mission incomplete: {len(timing)} rounds, "
                          f"{summary['runtime']['deadline_misses']} deadline misses")
    return _figures(summary, timing, relays, workdir, args)


def _figures(summary: dict[str, Any], timing: list[dict[str, Any]],
             relays: dict[int, TimedRelay], workdir: Path, args: argparse.Namespace
             ) -> dict[str, Any]:
    """The figures of one bench mission.

    Round overhead (ms): per communicating round, the Actor's wait from publishing the plan
    to the last accepted payload, minus the slowest Sensor's compute time for that round
    (plan taken from its inbox -> payload handed to the bus; each Sensor reports it);
    the median over the rounds. It is what messaging, wake-ups and scheduling add to a
    round; the Actor's own planning happens outside that window. Wire overhead (bytes per
    Sensor message): the TCP payload bytes that crossed the Sensor -> Actor relays between
    the first plan's publication and the last round's last arrival, per message, minus the
    mean Sensor payload (Zenoh framing, keep-alives in the window included). The Actor's
    and the relays' monotonic clock readings are comparable because CLOCK_MONOTONIC is
    system-wide on Linux.
    """
    compute: dict[int, dict[int, float]] = {}
    payload = messages = 0
    for sid in relays:
        rep = json.loads((workdir / "sensors" / f"sensor{sid}.json").read_text())
        compute[sid] = {r["t"]: r["compute_s"] for r in rep["rounds"]}
        payload += rep["payload_bytes_total"]
        messages += len(rep["rounds"])
    overhead = []
    for r in timing:
        slowest = max(compute[s].get(r["t"], 0.0) for s in r["active"])
        overhead.append(r["wait_s"] - slowest)
    t0 = timing[0]["published_at"]
    t1 = timing[-1]["published_at"] + timing[-1]["wait_s"] + 0.001
    wire_up = sum(rel.bytes_between("up", t0, t1) for rel in relays.values())
    wire_down = sum(rel.bytes_between("down", t0, t1) for rel in relays.values())
    plans = summary["wire"]["downlink_messages"]
    return {
        "round_overhead_ms_median": 1e3 * statistics.median(overhead),
        "round_overhead_ms_p90": 1e3 * _quantile(overhead, 0.9),
        "wire_overhead_bytes_per_message": (wire_up - payload) / messages,
        "wire_to_payload_ratio": wire_up / payload,
        "payload_bytes_mean": payload / messages,
        "framing_formula_bytes_per_message": summary["wire"]["uplink_framing_bytes"] / messages,
        "downlink_overhead_bytes_per_plan": (wire_down - summary["downlink_bytes"]) / plans,
        "round_wait_ms_median": 1e3 * statistics.median(r["wait_s"] for r in timing),
        "sensor_compute_ms_median": 1e3 * statistics.median(
            v for per in compute.values() for v in per.values()),
        "rounds": len(timing),
        "sensors": len(relays),
        "messages": messages,
    }


def _quantile(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


def _dot(line: str) -> None:
    parts = line.split()
    if len(parts) == 6 and parts[0] == "ROUND" and int(parts[2]) > 0:
        sys.stderr.write(".")
        sys.stderr.flush()

"""``tde launch``'s fault injection: the mission's ``[[fault]]`` table and ``--fault``, applied.

:class:`FaultInjector` follows the Actor's ``ROUND`` lines: a fault "at round R" is
injected when the line of round R - 1 arrives (that round has closed; the Actor is about
to plan round R). Mechanisms: signals for ``kill`` (SIGKILL, then the same Sensor command
again), ``freeze`` (SIGSTOP, SIGCONT) and ``restart-actor`` (SIGKILL, then the Actor again
with the same payload log on the same endpoint); a network (:class:`LocalFaultNet`: a
black-holing TCP relay for ``partition``, the Sensor's own link model for ``drop`` and
``rate``; or ``sim.launch_netns.NetnsFaultNet``: iptables and tc) for the rest. What the
system observed is :mod:`sim.launch_fault_report`'s. User guide: ``docs/faults.md``.
"""

from __future__ import annotations

import signal
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from common.mission import Fault
from common.mission.faults import LINK_KINDS, faults_as_tables
from common.mission.fields import MissionError
from common.mission.toml_text import toml_text
from common.tomlfile import read_toml
from sim.launch_procs import Launch, send_signal


class FaultNet(Protocol):
    """How the network faults reach a Sensor's link."""

    name: str

    def connect_for(self, sid: int, actor_port: int) -> str: ...
    def partition(self, sid: int) -> str: ...
    def heal(self, sid: int) -> None: ...
    def drop(self, sid: int, percent: float) -> str: ...
    def rate(self, sid: int, fault: Fault) -> str: ...
    def close(self) -> None: ...


class LocalFaultNet:
    """Without ``--netns``: a Sensor with a ``partition`` fault dials the Actor through a
    :class:`common.transport.tcp_relay.TcpRelay` that black-holes it for the partition;
    ``drop`` and ``rate`` are the Sensor's own link model (it reads the same fault table)."""

    name = "loopback"

    def __init__(self, partitioned: set[int], host: str = "127.0.0.1") -> None:
        self.partitioned, self.host = partitioned, host
        self.relays: dict[int, Any] = {}

    def connect_for(self, sid: int, actor_port: int) -> str:
        if sid not in self.partitioned:
            return f"tcp/{self.host}:{actor_port}"
        if sid not in self.relays:  # one relay per Sensor, kept across its restarts
            from common.transport.tcp_relay import TcpRelay

            self.relays[sid] = TcpRelay((self.host, actor_port), listen_host=self.host).start()
        return f"tcp/{self.host}:{self.relays[sid].port}"

    def partition(self, sid: int) -> str:
        self.relays[sid].partition()
        return "relay black hole"

    def heal(self, sid: int) -> None:
        self.relays[sid].heal()

    def drop(self, sid: int, percent: float) -> str:
        return "link model"

    def rate(self, sid: int, fault: Fault) -> str:
        return "link model"

    def close(self) -> None:
        for relay in self.relays.values():
            relay.stop()


@dataclass
class FaultRecord:
    """What the launcher did for one fault (monotonic seconds, the Actor's clock too)."""

    fault: Fault
    mechanism: str | None = None
    injected_at: float | None = None
    ended_at: float | None = None  # SIGCONT, heal, the drop's end
    restarted_at: float | None = None  # a killed Sensor or the Actor started again
    actor_first_round_at: float | None = None  # the restarted Actor's first ROUND line
    done: set[str] = field(default_factory=set)


class FaultInjector:
    """Injects ``faults`` into ``launch``'s processes as the rounds go (see the module)."""

    def __init__(self, launch: Launch, faults: Sequence[Fault], net: FaultNet,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.launch, self.net, self.clock = launch, net, clock
        self.records = [FaultRecord(f) for f in faults]
        self.timers: list[tuple[float, Callable[[], None]]] = []
        self.waiting_first_round: FaultRecord | None = None

    # -- what the launch loop calls ------------------------------------------------
    def on_line(self, line: str) -> None:
        """A ``ROUND t ...`` line of the Actor: inject what is due at round t + 1."""
        parts = line.split()
        if len(parts) != 6 or parts[0] != "ROUND" or not parts[1].isdigit():
            return
        if self.waiting_first_round is not None:
            self.waiting_first_round.actor_first_round_at = self.clock()
            self.waiting_first_round = None
        t = int(parts[1])  # "<=": a line lost across an Actor restart is caught up
        for rec in self.records:
            f = rec.fault
            if f.round <= t + 1 and "inject" not in rec.done:
                rec.done.add("inject")
                self._inject(rec)
            if f.kind == "kill" and f.restart_round is not None and f.restart_round <= t + 1 \
                    and "inject" in rec.done:
                self._restart_sensor(rec)
            if f.kind == "drop" and f.until_round is not None and f.until_round <= t \
                    and "inject" in rec.done and rec.ended_at is None:
                self._end_drop(rec)

    def tick(self) -> None:
        """Run the timed actions that are due (SIGCONT, heal, a restart after S seconds)."""
        now = self.clock()
        due = [a for at, a in self.timers if at <= now]
        self.timers = [(at, a) for at, a in self.timers if at > now]
        for action in due:
            action()

    def finish(self) -> None:
        """The mission is over: thaw frozen Sensors, heal partitions, drop pending restarts."""
        for rec in self.records:
            if rec.fault.kind in ("freeze", "partition") and rec.injected_at is not None \
                    and rec.ended_at is None:
                self._end(rec)
        self.timers.clear()

    def killed_on_purpose(self, sid: int) -> bool:
        """Whether Sensor ``sid``'s last process was SIGKILLed by a fault (not restarted)."""
        kills = [r for r in self.records if r.fault.kind == "kill" and r.fault.sensor == sid
                 and r.injected_at is not None]
        return bool(kills) and kills[-1].restarted_at is None

    # -- the faults -------------------------------------------------------------------
    def _inject(self, rec: FaultRecord) -> None:
        f, launch = rec.fault, self.launch
        sid = f.sensor
        rec.injected_at = self.clock()
        if f.kind == "kill":
            send_signal(launch.child(f"sensor{sid}"), signal.SIGKILL)
            rec.mechanism = "SIGKILL"
            if f.restart_after_s is not None:
                self._after(f.restart_after_s, lambda: self._restart_sensor(rec))
        elif f.kind == "freeze":
            send_signal(launch.child(f"sensor{sid}"), signal.SIGSTOP)
            rec.mechanism = "SIGSTOP/SIGCONT"
            self._after(f.duration_s, lambda: self._end(rec))
        elif f.kind == "partition":
            rec.mechanism = self.net.partition(sid)
            self._after(f.duration_s, lambda: self._end(rec))
        elif f.kind == "drop":
            rec.mechanism = self.net.drop(sid, f.percent)
        elif f.kind == "rate":
            rec.mechanism = self.net.rate(sid, f)
        else:
            self._restart_actor(rec)

    def _after(self, seconds: float | None, action: Callable[[], None]) -> None:
        self.timers.append((self.clock() + float(seconds or 0.0), action))

    def _end(self, rec: FaultRecord) -> None:
        if rec.ended_at is not None:
            return
        rec.ended_at = self.clock()
        sid = rec.fault.sensor
        if rec.fault.kind == "freeze":
            send_signal(self.launch.child(f"sensor{sid}"), signal.SIGCONT)
        else:
            self.net.heal(sid)

    def _end_drop(self, rec: FaultRecord) -> None:
        rec.ended_at = self.clock()
        self.net.drop(rec.fault.sensor, 0.0)

    def _restart_sensor(self, rec: FaultRecord) -> None:
        if rec.restarted_at is None and self.launch.actor().running:
            child = self.launch.child(f"sensor{rec.fault.sensor}")
            if child.running:  # the kill is not through yet
                child.process.wait(timeout=10)
            rec.restarted_at = self.clock()
            self.launch.start_sensor(rec.fault.sensor)

    def _restart_actor(self, rec: FaultRecord) -> None:
        old = self.launch.actor()
        send_signal(old, signal.SIGKILL)
        old.process.wait(timeout=10)
        rec.mechanism = "SIGKILL, restarted with the payload log"
        self.launch.start_actor()  # the same port: the Sensors dial it again
        rec.restarted_at = self.clock()
        self.waiting_first_round = rec


# ------------------------------------------------------------------ the children's mission
def children_mission(config: Path | None, faults: Sequence[Fault], out: Path) -> Path:
    """Write the mission every child reads: the user's file (its map path made absolute)
    with ``faults`` as its ``[[fault]]`` table; returns its path."""
    data: dict[str, Any] = dict(read_toml(config, MissionError, what="mission file")) \
        if config is not None else {}
    mission = dict(data.get("mission", {}))
    if config is not None and mission.get("map", "default") != "default":
        path = Path(mission["map"])
        mission["map"] = str(path if path.is_absolute() else config.resolve().parent / path)
    if mission:
        data["mission"] = mission
    data.pop("fault", None)
    if faults:
        data["fault"] = faults_as_tables(faults)
    out.write_text(toml_text(data))
    return out


def child_faults(faults: Sequence[Fault], netns: bool) -> list[Fault]:
    """The faults the children apply themselves: a Sensor's ``drop`` and ``rate`` through
    its link model, except with ``--netns`` (then iptables and tc do it, in the launcher)."""
    return [f for f in faults if not (netns and f.kind in LINK_KINDS)]

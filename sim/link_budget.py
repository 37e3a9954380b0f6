"""The link-budget experiment: r_cost and r_bits against the Sensors' uplink rate (issue 6).

Scenario 1 with l = 10 in-process, every Sensor's uplink through its own token bucket
(:class:`common.transport.link_model.TokenBucketLink`) on a virtual clock
(:func:`run_link_episode`);
``--netns`` runs real processes with ``tbf`` shaping instead (:mod:`sim.link_budget_netns`).
r_cost is Eq. (time_ratio); r_bits is Eq. (bit_ratio) against the same episode with
unlimited links (:func:`summarise`). Rates in kbit/s (1000 bit/s), times in s. The model
and the measurements: ``docs/faults.md``, "The link budget".
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from actor.planner import path_cost
from actor.rounds import ActorNode, run_rounds
from common.codebook import Codebook, default_codebook
from common.codec import HEADER_BYTES
from common.grid import Cell, GridMap
from common.messages import PlanMessage
from common.methods import method
from common.params import Params
from common.transport.link_model import LinkBudget, TokenBucketLink
from sim.episode import EpisodeSetup, InProcessExchange, episode_setup
from sim.metrics import cost_ratios, mean_ci95


@dataclass(frozen=True)
class LinkSetup:
    """The per-Sensor uplink of one run: rate in kbit/s (None: unlimited) and timing in s."""

    rate_kbps: float | None
    round_s: float = 0.1
    deadline_s: float = 0.1
    max_delay_s: float = 0.2
    burst_s: float = 0.1

    def budget(self) -> LinkBudget | None:
        """Rate ``r`` in bit/s, a bucket of ``burst_s * r`` bits (at least one header)."""
        if self.rate_kbps is None:
            return None
        rate = 1000.0 * self.rate_kbps
        burst = max(8 * HEADER_BYTES, math.ceil(rate * self.burst_s))
        return LinkBudget(rate_bps=rate, burst_bits=burst, max_delay_s=self.max_delay_s)


@dataclass(frozen=True)
class LinkEpisode:
    """One episode's outcome over the modelled links."""

    reached_goal: bool
    cost: float
    steps: int
    bits: int  # body bits the Actor accepted, Eq. (bit_abstr)
    offered_bits: int  # payload bits (header included) the Sensors handed to their links
    rounds: int  # communicating rounds
    on_time: int
    late: int
    dropped: int


def run_link_episode(grid: GridMap, params: Params, starts: Sequence[Cell], setup: LinkSetup,
                     *, method_name: str = "tde", codebook: Codebook | None = None
                     ) -> LinkEpisode:
    """:func:`sim.episode.run_episode`'s rounds with each Sensor's payloads through its bucket.

    Round ``t`` starts at ``tau_t = t * round_s``: the Actor moves one cell per round, and
    a round lasts ``round_s`` (the move), at least as long as the Actor waits. Every
    active Sensor answers the plan at once: its payload (8 x bytes, header included) is
    offered to its bucket at ``tau_t``, and the departure time ``d`` decides
    (:func:`payload_on_time`).
    """
    es = episode_setup(grid, params, method(method_name), list(starts),
                       codebook or default_codebook())
    exchange = _LinkExchange(es, setup)
    es.node.observe_here()
    t = run_rounds(es.node, exchange, record=False)
    es.close()
    actor = es.actor
    return LinkEpisode(
        reached_goal=actor.at_goal,
        cost=path_cost(grid.values, actor.trajectory, a=es.params.a, eps=es.params.eps),
        steps=t, bits=int(sum(actor.stats.body_bits.values())), **exchange.counts)


class _LinkExchange(InProcessExchange):
    """The in-memory round, each payload admitted only if its bucket delivers it in time."""

    def __init__(self, es: EpisodeSetup, setup: LinkSetup) -> None:
        super().__init__(es)
        budget = setup.budget()
        self.links = {f"s/{n.logic.sensor_id}": TokenBucketLink(budget, clock=lambda: 0.0)
                      for n in es.nodes} if budget else {}
        self.link_setup = setup
        self.counts = {"offered_bits": 0, "rounds": 0, "on_time": 0, "late": 0, "dropped": 0}

    def exchange(self, node: ActorNode, plan: PlanMessage, active: list[int]) -> None:
        if active:
            self.counts["rounds"] += 1
        super().exchange(node, plan, active)

    def take(self, node: ActorNode, key: str, payload: bytes, t: int) -> None:
        if payload_on_time(self.links.get(key), len(payload), t, self.link_setup, self.counts):
            node.logic.receive(key, payload)


def payload_on_time(link: TokenBucketLink | None, nbytes: int, t: int, setup: LinkSetup,
                    counts: dict[str, int]) -> bool:
    """Offer one payload at the start of round ``t``; count it as on time, late or dropped.

    On time (``d - tau_t <= deadline_s``): the Actor uses it in round ``t``. Later: LATE
    (it would reach the Actor in a later round, which finds it STALE, as the runtime
    does). One that would wait more than ``max_delay_s`` in the queue, or is larger than
    the bucket, is DROPPED (never sent).
    """
    counts["offered_bits"] += 8 * nbytes
    if link is not None:
        now = t * setup.round_s
        decision = link.offer(8 * nbytes, now=now)
        if decision.dropped:
            counts["dropped"] += 1
            return False
        if decision.deliver_at - now > setup.deadline_s:  # type: ignore[operator]
            counts["late"] += 1
            return False
    counts["on_time"] += 1
    return True


# ------------------------------------------------------------------ the experiment
def run_link_budget(grid: GridMap, params: Params, rates_kbps: Sequence[float], *, sims: int,
                    seed: int, setup: LinkSetup = LinkSetup(None), n_sensors: int = 3,
                    ell: int = 10,
                    episode: Callable[..., LinkEpisode] = run_link_episode,
                    progress: Callable[[int, int], None] | None = None,
                    executor: Callable | None = None) -> tuple[list[dict], dict]:
    """Every rate (and the unlimited reference) on ``sims`` episodes; (rows, summary).
    ``executor``: the episodes run there (sim.cluster.DaskExecutor, with
    :func:`run_link_episode`), the rows in the same order as here."""
    from dataclasses import replace

    from common.world import episode_starts
    from sim.episode import run_episode

    params = params.replace(ell=ell)
    c_max = run_episode(grid, params, method("uninformed")).cost
    levels: list[float | None] = [None, *rates_kbps]
    rows, total, done = [], sims * len(levels), 0
    if executor is not None:
        tasks = [(i, rate, episode_starts(seed, i, n_sensors, grid, params))
                 for i in range(sims) for rate in levels]
        shared = (grid.values, grid.source, params, setup, default_codebook())
        rows = _run_on(executor, tasks, shared, progress)
        return rows, summarise(rows, rates_kbps, c_max, setup)
    for i in range(sims):
        starts = episode_starts(seed, i, n_sensors, grid, params)
        for rate in levels:
            ep = episode(grid, params, starts, replace(setup, rate_kbps=rate))
            rows.append({"rate_kbps": rate, "sim": i, **ep.__dict__})
            done += 1
            if progress:
                progress(done, total)
    return rows, summarise(rows, rates_kbps, c_max, setup)


def _run_on(executor: Callable, tasks: list[tuple], shared: tuple,
            progress: Callable[[int, int], None] | None) -> list[dict]:
    """The episode runs of ``tasks`` on ``executor``, in task order."""
    done: dict[int, dict] = {}

    def take(k: int, row: dict) -> None:
        done[k] = row
        if progress:
            progress(len(done), len(tasks))

    executor(_link_task, tasks, shared, take)
    return [done[k] for k in range(len(tasks))]


def _link_task(shared: tuple, task: tuple) -> dict:
    """One episode run on an executor's worker; ``shared`` was sent to the workers once."""
    from dataclasses import replace

    values, source, params, setup, codebook = shared
    i, rate, starts = task
    ep = run_link_episode(GridMap(values, source=source), params, starts,
                          replace(setup, rate_kbps=rate), codebook=codebook)
    return {"rate_kbps": rate, "sim": i, **ep.__dict__}


def summarise(rows: list[dict], rates_kbps: Sequence[float], c_max: float,
              setup: LinkSetup) -> dict:
    """Per rate: r_cost, r_bits (95% CI), late and dropped payloads per round, success.

    r_cost = C(i) / C_max (the Uninformed cost), Eq. (time_ratio); r_bits = B(i) / B_max(i),
    Eq. (bit_ratio), with B the body bits the Actor accepted and B_max(i) those of the same
    episode with unlimited links (the reference row ``rate_kbps = None``; 0 where that
    episode sent nothing).
    """
    ref = {r["sim"]: r["bits"] for r in rows if r["rate_kbps"] is None}
    out = []
    for rate in [*rates_kbps, None]:
        sel = [r for r in rows if r["rate_kbps"] == rate]
        rc = cost_ratios([r["cost"] for r in sel], c_max)
        rb = [r["bits"] / ref[r["sim"]] if ref[r["sim"]] else 0.0 for r in sel]
        for r, c, b in zip(sel, rc, rb, strict=True):
            r["cost_ratio"], r["bits_ratio"] = float(c), float(b)
        rounds = sum(r["rounds"] for r in sel) or 1
        (r_cost, r_cost_ci), (r_bits, r_bits_ci) = mean_ci95(rc), mean_ci95(rb)
        out.append({
            "rate_kbps": rate, "r_cost": r_cost, "r_cost_ci95": r_cost_ci,
            "r_bits": r_bits, "r_bits_ci95": r_bits_ci,
            "late_payloads": sum(r["late"] for r in sel),
            "dropped_payloads": sum(r["dropped"] for r in sel),
            "on_time_payloads": sum(r["on_time"] for r in sel),
            "late_per_round": sum(r["late"] for r in sel) / rounds,
            "dropped_per_round": sum(r["dropped"] for r in sel) / rounds,
            "success_rate": sum(r["reached_goal"] for r in sel) / len(sel),
            "sims": len(sel),
        })
    return {"rates": out[:-1], "unlimited": out[-1], "c_max": c_max,
            "setup": {k: v for k, v in setup.__dict__.items() if k != "rate_kbps"}}


# ------------------------------------------------------------------ outputs
def write_outputs(out, rows: list[dict], summary: dict) -> list[str]:
    """episodes.csv, summary.json, rates.csv and link_budget.png (log x axis) in ``out``."""
    import csv
    import json
    from pathlib import Path

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with (out / "episodes.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    per_rate = [*summary["rates"], summary["unlimited"]]
    with (out / "rates.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(per_rate[0]))
        w.writeheader()
        w.writerows(per_rate)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    plot(summary, out / "link_budget.png")
    return ["episodes.csv", "rates.csv", "summary.json", "link_budget.png"]


def plot(summary: dict, path) -> None:
    """r_cost and r_bits (95% CI bars) against the uplink rate, log x axis; PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    rates = summary["rates"]
    x = [r["rate_kbps"] for r in rates]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), dpi=120)
    for ax, key, label in ((axes[0], "r_cost", "r_cost"), (axes[1], "r_bits", "r_bits")):
        ax.errorbar(x, [r[key] for r in rates], yerr=[r[key + "_ci95"] for r in rates],
                    marker="o", capsize=3)
        ax.axhline(summary["unlimited"][key], ls="--", color="grey", label="unlimited link")
        ax.set_xscale("log")
        ax.set_xticks(x, [f"{v:g}" for v in x])
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel("Sensor uplink rate (kbit/s)")
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    fig.suptitle(f"link budget: {summary.get('model', 'bus')} model, "
                 f"{summary['unlimited']['sims']} episodes per rate", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)

"""``tde experiment link-budget``: flags and the command (the logic is in sim/link_budget.py)."""

from __future__ import annotations

import argparse
import json
import math
import sys

from common.cli.argtypes import pos_float


def _rates(text: str) -> list[float]:
    try:
        rates = [float(p) for p in text.split(",") if p.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected rates like 2,4,8 (kbit/s), got {text!r}"
                                         ) from None
    if not rates or not all(math.isfinite(r) and r > 0 for r in rates):
        raise argparse.ArgumentTypeError(f"rates must be finite and > 0 kbit/s, got {text!r}")
    if len(set(rates)) != len(rates):
        raise argparse.ArgumentTypeError(f"rates must be distinct, got {text!r}")
    return [int(r) if r.is_integer() else r for r in rates]


def add_arguments(e: argparse.ArgumentParser) -> None:
    """The link-budget flags of ``tde experiment`` (ignored by the scenarios)."""
    g = e.add_argument_group("link-budget")
    g.add_argument("--rates", type=_rates, default=[2, 4, 8, 16, 64], metavar="R1,R2",
                   help="Sensor uplink rates, kbit/s (default 2,4,8,16,64)")
    g.add_argument("--netns", action="store_true",
                   help="real tbf-shaped links in network namespaces (root; slow)")
    g.add_argument("--round-s", type=pos_float, default=0.1,
                   help="bus model: seconds per round (default 0.1)")
    g.add_argument("--deadline-s", type=pos_float, default=0.1,
                   help="a payload later than this after the plan is late (default 0.1 s)")
    g.add_argument("--max-delay-s", type=pos_float, default=0.2,
                   help="bus model: a payload queued longer is dropped (default 0.2 s)")
    g.add_argument("--burst-s", type=pos_float, default=0.1,
                   help="bus model: token bucket = rate x this (default 0.1 s)")


def run_link_budget_cmd(args: argparse.Namespace) -> int:
    from common.errors import UserError
    from sim.cluster import executor_for
    from sim.link_budget import LinkSetup, run_link_budget, write_outputs
    from sim.mission_args import resolve_mission

    if args.netns and getattr(args, "cluster", None):
        raise UserError("--netns runs its episodes in this host's namespaces: drop --cluster")
    grid, params = resolve_mission(args)
    setup = LinkSetup(None, round_s=args.round_s, deadline_s=args.deadline_s,
                      max_delay_s=args.max_delay_s, burst_s=args.burst_s)

    def progress(done: int, total: int) -> None:
        print(f"link-budget: {done}/{total} episodes", file=sys.stderr, flush=True)

    episode = None
    if args.netns:
        from sim.link_budget_netns import netns_episode

        episode = netns_episode
    with executor_for(getattr(args, "cluster", None)) as executor:
        rows, summary = run_link_budget(grid, params, args.rates, sims=args.sims,
                                        seed=args.seed, setup=setup, progress=progress,
                                        executor=executor,
                                        **({"episode": episode} if episode else {}))
    summary.update(model="netns" if args.netns else "bus", seed=args.seed, map=grid.source)
    files = write_outputs(args.out, rows, summary)
    if args.json:
        print(json.dumps(summary))
    else:
        print("| rate kbit/s | r_cost | r_bits | late/round | dropped/round |")
        print("|---|---|---|---|---|")
        for r in [*summary["rates"], summary["unlimited"]]:
            rate = "unlimited" if r["rate_kbps"] is None else f"{r['rate_kbps']:g}"
            print(f"| {rate} | {r['r_cost']:.3f} ± {r['r_cost_ci95']:.3f} | "
                  f"{r['r_bits']:.3f} ± {r['r_bits_ci95']:.3f} | {r['late_per_round']:.3f} | "
                  f"{r['dropped_per_round']:.3f} |")
        print(f"wrote {', '.join(str(args.out / f) for f in files)}")
    return 0

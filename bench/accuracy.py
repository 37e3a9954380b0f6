"""``tde bench accuracy``: how close the decoder's Clarabel answers are to the optimum.

Records every component the decoder hands to Clarabel in one Scenario-1 episode (3 Sensors,
l = 10, quantised payloads, the default map; :func:`record_clarabel_components`) and
polishes a seeded sample of the answers to certified optima (:func:`polish_errors`): the
errors in map-value units, and the solve and polish times side by side. Why the answers
are off at all, and the measured errors: ``docs/design.md``, "Decoder" ("Accuracy").
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from common.cli.argtypes import nonneg_int, pos_int
from common.decoding import ActiveSet, active_set_newton, clarabel_calls, kkt_residuals
from common.maps import default_map
from common.methods import method
from common.params import Params
from common.world import episode_starts
from sim.episode import run_episode
from sim.experiments import SCENARIOS

#: largest KKT residual of a polished point counted as the optimum
POLISH_TOL = 1e-11


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--episode", type=nonneg_int, default=0, help="Scenario-1 episode index")
    p.add_argument("--sample", type=pos_int, default=200,
                   help="components polished (seeded sample)")
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument("--json", action="store_true", help="print one JSON object")


def record_clarabel_components(grid, params: Params, starts) -> list[tuple]:
    """Every ``(problem, answer, seconds)`` the decoder gave Clarabel in one l = 10 episode:
    the encoder's and the Actor's (step 5 of :func:`common.decoding.decode`)."""
    with clarabel_calls() as seen:
        run_episode(grid, params.replace(ell=10), method("tde"), starts)
    return seen


def _largest(residuals) -> float:
    return max(float(np.max(r, initial=0.0)) for r in residuals)


def polish_errors(components: list[tuple], rng: np.random.Generator, sample: int) -> dict:
    """The errors of Clarabel's answers on a sample of ``components``.

    Each sampled answer is polished with the active-set Newton method
    (:func:`common.decoding.active_set_newton`, from the constraints the answer
    holds to within 1e-7). Where the polished point is certified (its active set settled
    and every KKT residual of :func:`common.decoding.kkt_residuals` below ``POLISH_TOL``)
    it is the optimum to within rounding, and its distance to Clarabel's answer (max over
    cells) is that answer's error: the median, 90th and 99th percentiles and maximum, the
    share certified, and the median time of a component's Clarabel solve and of its
    polishing.
    """
    pick = rng.choice(len(components), size=min(sample, len(components)), replace=False)
    errors, solve_s, polish_s = [], [], []
    for i in sorted(pick.tolist()):
        bp, x, seconds = components[i]
        t0 = time.perf_counter()
        res = active_set_newton(bp, x, ActiveSet.violated(bp, x, slack=1e-7), max_rounds=6)
        polish_s.append(time.perf_counter() - t0)
        solve_s.append(seconds)
        if res.settled and _largest(kkt_residuals(bp, res.x, res.multipliers)) < POLISH_TOL:
            errors.append(float(np.max(np.abs(x - res.x))))
    e = np.array(errors) if errors else np.full(1, np.nan)
    return {
        "components": len(components),
        "sampled": int(pick.size),
        "certified": len(errors),
        "error_median": float(np.median(e)),
        "error_p90": float(np.percentile(e, 90)),
        "error_p99": float(np.percentile(e, 99)),
        "error_max": float(np.max(e)),
        "clarabel_ms_median": 1e3 * float(np.median(solve_s)) if solve_s else float("nan"),
        "polish_ms_median": 1e3 * float(np.median(polish_s)) if polish_s else float("nan"),
    }


def run(args: argparse.Namespace) -> int:
    grid, params = default_map(), Params()
    s1 = SCENARIOS["scenario1"]
    starts = episode_starts(args.seed, args.episode, s1.n_sensors, grid, params)
    print(f"[bench accuracy] Scenario-1 episode {args.episode}, l = 10: recording the "
          "components solved by Clarabel", file=sys.stderr)
    components = record_clarabel_components(grid, params, starts)
    print(f"[bench accuracy] polishing {min(args.sample, len(components))} of "
          f"{len(components)}", file=sys.stderr)
    out = polish_errors(components, np.random.default_rng(args.seed), args.sample)
    if args.json:
        print(json.dumps(out))
    else:
        print(f"Clarabel components of one Scenario-1 episode: {out['components']}; "
              f"{out['certified']} of {out['sampled']} sampled polished to the optimum "
              f"(KKT residuals < {POLISH_TOL:g})")
        print(f"error of Clarabel's answer (max over cells): median {out['error_median']:.1e}, "
              f"p90 {out['error_p90']:.1e}, p99 {out['error_p99']:.1e}, "
              f"max {out['error_max']:.1e}")
        print(f"time per component (median): Clarabel {out['clarabel_ms_median']:.1f} ms, "
              f"polishing its answer {out['polish_ms_median']:.1f} ms")
    return 0

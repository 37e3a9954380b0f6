"""``tde bench decoder``: our decoder against the direct whole-map model, in one run.

On a seeded case (:func:`build_case`), exact and quantised, side by side
(:func:`measure_mode`): one full decode by :func:`common.decoding.decode` against the direct
cvxpy + Clarabel model (:func:`direct_decode`), the median encoder step
(:func:`encoder_steps`), and the largest difference between the two answers. All in one
process on one core (:func:`run`). Measured figures: ``README.md``, "Benchmarks".
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from dataclasses import dataclass

import numpy as np

from common.constraints import Abstraction, ConstraintSet
from common.grid import window_fits, window_indices

N_SENSORS = 3
STEPS = 60
HISTORY = 20
ACTOR_STEPS = 40
KING = [(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1)]


@dataclass(frozen=True)
class SensorStep:
    centre: tuple[int, int]
    theta: int


@dataclass(frozen=True)
class BenchCase:
    truth: np.ndarray  # (H, W)
    walks: tuple[tuple[SensorStep, ...], ...]  # per Sensor
    actor_cells: np.ndarray  # flat indices the Actor observed exactly


def build_case(seed: int) -> BenchCase:
    """The seeded scenario (positions and templates; values are attached per mode).

    The 64 x 64 default map (:func:`common.maps.default_map`), 3 Sensors on seeded random
    walks of 60 king moves (one of the 8 neighbours or staying; 7 x 7 windows that always
    fit on the map, a seeded random template from the default codebook at each step), and
    the Actor's exact 5 x 5 observations along a seeded walk from the paper's start
    towards its goal. Exact mode is the paper's model; quantised mode puts means and
    variances through the codec's 12-bit quantisers, with half-step tolerances.
    """
    from common.codebook import default_codebook
    from common.maps import default_map

    rng = np.random.default_rng(seed)
    truth = np.asarray(default_map(64).values)
    shape = truth.shape
    K = len(default_codebook())
    walks = []
    for _ in range(N_SENSORS):
        centre = (int(rng.integers(3, shape[0] - 3)), int(rng.integers(3, shape[1] - 3)))
        steps = []
        while len(steps) < STEPS:
            steps.append(SensorStep(centre, int(rng.integers(1, K + 1))))
            while True:
                dr, dc = KING[int(rng.integers(0, len(KING)))]
                nxt = (centre[0] + dr, centre[1] + dc)
                if window_fits(nxt, (7, 7), shape):
                    centre = nxt
                    break
        walks.append(tuple(steps))
    return BenchCase(truth, tuple(walks), np.unique(_actor_path(rng, shape)))


def _actor_path(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    pos, goal = np.array([6, 29]), np.array([43, 25])
    seen = []
    for _ in range(ACTOR_STEPS):
        seen.append(window_indices((int(pos[0]), int(pos[1])), (5, 5), shape))
        step = np.sign(goal - pos)
        axis = int(rng.integers(0, 2)) if np.all(step != 0) else int(np.argmax(step != 0))
        pos = pos.copy()
        pos[axis] += step[axis] if step[axis] != 0 else rng.choice([-1, 1])
        pos = np.clip(pos, 0, np.array(shape) - 1)
    flat = np.concatenate(seen)
    return flat[flat >= 0]


def abstraction(case: BenchCase, step: SensorStep, *, quantised: bool, sensor: int = -1,
                t: int = -1, theta: int | None = None) -> Abstraction:
    """The abstraction a Sensor at ``step`` sends (through the quantisers if ``quantised``)."""
    from common.codebook import default_codebook
    from common.codec import PayloadFormat
    from common.compression import compress, place

    theta = step.theta if theta is None else theta
    template = default_codebook().template(theta)
    shape = case.truth.shape
    window = case.truth.ravel()[window_indices(step.centre, (7, 7), shape)]
    o, V = compress(window, template)
    cells, group = place(template, step.centre, shape)
    mean_tol = var_tol = 0.0
    if quantised:
        fmt = PayloadFormat()
        qm, qv = fmt.mean_quantiser, fmt.var_quantiser
        o, V = qm.decode(qm.encode(o)), qv.decode(qv.encode(V))
        mean_tol, var_tol = qm.tolerance, qv.tolerance
    return Abstraction(theta=theta, cells=cells, group=group, mean=o, variance=V,
                       mean_tol=mean_tol, var_tol=var_tol, sender=sensor, t=t)


def actor_set(case: BenchCase, *, quantised: bool) -> ConstraintSet:
    """The Actor's C_t^A: every Sensor's abstractions and its own exact observations."""
    cs = ConstraintSet(case.truth.size)
    for s, walk in enumerate(case.walks):
        for t, step in enumerate(walk):
            cs.add(abstraction(case, step, quantised=quantised, sensor=s, t=t))
    cells = case.actor_cells
    cs.observe_exact(cells, case.truth.ravel()[cells])
    return cs


def direct_decode(cs: ConstraintSet) -> tuple[np.ndarray, float, float, str]:
    """The direct model as a modeller writes it: ``(x, total s, Clarabel solve s, status)``.

    All N cells are variables; per abstraction ``A^theta x == o`` (or within the
    tolerance) and per compressed cell a sum-of-squares bound (centred in quantised mode).
    """
    import cvxpy as cp
    import scipy.sparse as sp

    start = time.perf_counter()
    n = cs.n_cells
    x = cp.Variable(n)
    cons = [x >= 0, x <= 1]
    seen = np.flatnonzero(~np.isnan(cs.exact))
    if seen.size:
        cons.append(x[seen] == cs.exact[seen])
    for ab in cs.abstractions:
        A = sp.csr_matrix((1.0 / ab.sizes[ab.group], (ab.group, ab.cells)), shape=(ab.k, n))
        exact = ab.mean_tol == 0.0 and ab.var_tol == 0.0
        cons.append(A @ x == ab.mean if exact else cp.abs(A @ x - ab.mean) <= ab.mean_tol)
        if ab.variance is None:
            continue
        for i in range(ab.k):
            xi = x[ab.members(i)]
            centre = ab.mean[i] if exact else cp.sum(xi) / ab.sizes[i]
            cons.append(cp.sum_squares(xi - centre) <= ab.sizes[i] * (ab.variance[i] + ab.var_tol))
    prob = cp.Problem(cp.Minimize(cp.sum_squares(x - 0.5)), cons)
    prob.solve(solver=cp.CLARABEL)
    total = time.perf_counter() - start
    value = np.full(n, np.nan) if x.value is None else np.asarray(x.value)
    return value, total, float(prob.solver_stats.solve_time or 0.0), str(prob.status)


# -- measurements ---------------------------------------------------------------------


def _median_time(fn, repeats: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), out


def encoder_steps(case: BenchCase, *, quantised: bool,
                  sample_steps: tuple[int, ...] = (20, 30, 40, 50, 59)) -> list[float]:
    """Seconds of each sampled encoder step: for every template, ``decode_with`` on the
    Sensor's 20-step history plus the uncertainty bound (the base decode, which the
    running encoder has cached from its previous step, is done before the clock starts)."""
    from common.codebook import default_codebook
    from common.decoding import IncrementalDecoder

    K = len(default_codebook())
    times = []
    for s, walk in enumerate(case.walks):
        for t in sample_steps:
            dec = IncrementalDecoder(case.truth.size)
            for tau in range(t - HISTORY, t):
                dec.add(abstraction(case, walk[tau], quantised=quantised, sensor=s, t=tau))
            dec.decode()
            cands = [abstraction(case, walk[t], quantised=quantised, sensor=s, t=t, theta=th)
                     for th in range(1, K + 1)]
            start = time.perf_counter()
            for cand in cands:
                dec.decode_with(cand)
                dec.uncertainty_bound_with(cand)
            times.append(time.perf_counter() - start)
    return times


def measure_mode(case: BenchCase, *, quantised: bool, repeats: int) -> dict[str, float]:
    """One mode's figures: the median full decode, ours and the direct model's (timed from
    model construction to solution), their ratio and the ratio against Clarabel's own
    solve time on the direct model; the median encoder step (3 Sensors x 5 sampled
    steps); the largest difference between the two answers."""
    from common.decoding import decode

    mode = "quantised" if quantised else "exact"
    cs = actor_set(case, quantised=quantised)
    _progress(f"{mode}: our decoder, {repeats} full decodes")
    decode(cs)  # warm-up (imports, first-call costs)
    ours, result = _median_time(lambda: decode(cs), repeats)
    _progress(f"{mode}: direct cvxpy model, {repeats} solves (seconds each)")
    direct = [direct_decode(cs) for _ in range(repeats)]
    total = statistics.median(d[1] for d in direct)
    solve = statistics.median(d[2] for d in direct)
    _progress(f"{mode}: encoder steps")
    steps = encoder_steps(case, quantised=quantised)
    return {
        f"ours_full_decode_ms_{mode}": 1e3 * ours,
        f"direct_total_s_{mode}": total,
        f"direct_clarabel_solve_s_{mode}": solve,
        f"full_decode_speedup_{mode}": total / ours,
        f"clarabel_solve_speedup_{mode}": solve / ours,
        f"encoder_step_ms_{mode}": 1e3 * statistics.median(steps),
        f"encoder_step_max_ms_{mode}": 1e3 * max(steps),
        f"max_abs_diff_{mode}": float(np.max(np.abs(direct[0][0] - result.xhat))),
        f"direct_status_{mode}": direct[0][3],
        f"ours_status_{mode}": result.status.value,
        f"components_{mode}": result.n_components,
        f"fast_path_{mode}": result.n_fast_path,
        f"newton_{mode}": result.n_newton,
        f"clarabel_calls_{mode}": result.n_solver_calls,
    }


def _progress(text: str) -> None:
    print(f"[bench decoder] {text}", file=sys.stderr, flush=True)


TARGETS = {
    "full_decode_speedup_exact": (">=", 300.0),
    "full_decode_speedup_quantised": (">=", 50.0),
    "encoder_step_ms_exact": ("<=", 20.0),
    "encoder_step_ms_quantised": ("<=", 40.0),
    "max_abs_diff": ("<=", 1e-6),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--seed", type=int, default=0, help="scenario seed (default 0)")
    parser.add_argument("--repeats", type=int, default=3,
                        help="timed repetitions of each full decode (median; default 3)")


def run(args: argparse.Namespace) -> int:
    """Both modes in one process on one core: Clarabel's direct solver is single-threaded
    and our dense algebra is small; run under ``OPENBLAS_NUM_THREADS=1`` to pin BLAS too
    (the setting is printed)."""
    import os

    from common.errors import UserError

    if args.repeats < 1:
        raise UserError(f"--repeats must be >= 1, got {args.repeats}")
    _progress(f"building the seed-{args.seed} case: 64x64 default map, {N_SENSORS} Sensors x "
              f"{STEPS} steps, Actor path")
    case = build_case(args.seed)
    out: dict[str, object] = {"seed": args.seed, "repeats": args.repeats,
                              "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS", "default")}
    for quantised in (False, True):
        out.update(measure_mode(case, quantised=quantised, repeats=args.repeats))
    out["max_abs_diff"] = out["max_abs_diff_exact"]
    out["targets_met"] = {k: (out[k] >= v if op == ">=" else out[k] <= v)
                          for k, (op, v) in TARGETS.items()}
    if args.json:
        print(json.dumps(out))
    else:
        _print_table(out)
    return 0


def _print_table(out: dict[str, object]) -> None:
    print(f"tde bench decoder (seed {out['seed']}, median of {out['repeats']}, "
          f"OPENBLAS_NUM_THREADS={out['blas_threads']})")
    for mode in ("exact", "quantised"):
        print(f"  {mode}:")
        print(f"    full decode, ours        {out[f'ours_full_decode_ms_{mode}']:9.2f} ms "
              f"({out[f'ours_status_{mode}']}; {out[f'components_{mode}']} components: "
              f"{out[f'fast_path_{mode}']} fast path, {out[f'newton_{mode}']} active-set, "
              f"{out[f'clarabel_calls_{mode}']} Clarabel)")
        print(f"    full decode, direct      {out[f'direct_total_s_{mode}']:9.3f} s "
              f"(Clarabel solve {out[f'direct_clarabel_solve_s_{mode}']:.3f} s, "
              f"{out[f'direct_status_{mode}']})")
        print(f"    speedup                  {out[f'full_decode_speedup_{mode}']:9.1f} x "
              f"(vs Clarabel's solve time alone: {out[f'clarabel_solve_speedup_{mode}']:.1f} x)")
        print(f"    encoder step (median)    {out[f'encoder_step_ms_{mode}']:9.2f} ms "
              f"(max {out[f'encoder_step_max_ms_{mode}']:.2f} ms)")
        print(f"    max |ours - direct|      {out[f'max_abs_diff_{mode}']:9.2e}")
    met = out["targets_met"]
    print("  targets: " + ", ".join(f"{k} {'met' if ok else 'MISSED'}" for k, ok in met.items()))

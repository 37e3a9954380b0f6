"""The one Clarabel adapter, and the decoder's projection problem through it.

:func:`solve_conic` solves ``min 1/2 x^T P x + q^T x  s.t.  A x + s = b,  s in K``, ``K``
a product, in this order, of a zero cone (``n_zero`` rows), a non-negative cone
(``n_nonneg`` rows) and second-order cones of the given sizes (``{(t, y): ||y|| <= t}``,
``t`` first), through Clarabel's native Python API (no modelling layer). Clarabel's
status is mapped explicitly onto :class:`SolverStatus`; bad problem data or settings
raise :class:`SolverError`. No other module talks to Clarabel.

:func:`solve_ball_projection` / :func:`solve_ball_projection_lazily` solve a
:class:`common.projection.BallProjection` (the decoder's QP) with Clarabel. The problem,
its certificate and the other methods live in :mod:`common.projection` and
:mod:`common.projection_newton`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

import clarabel
import numpy as np
import scipy.sparse as sp

from common.errors import TdeError
from common.projection import BallProjection, Multipliers


class SolverError(TdeError, ValueError):
    """The problem handed to the solver is malformed or a setting is invalid."""


class SolverStatus(Enum):
    OPTIMAL = "optimal"
    ALMOST_OPTIMAL = "almost_optimal"
    INFEASIBLE = "infeasible"
    NUMERICAL_ERROR = "numerical_error"
    MAX_ITER = "max_iter"


# Explicit map of every Clarabel status (by name, as clarabel.SolverStatus prints it).
_STATUS: dict[str, SolverStatus] = {
    "Solved": SolverStatus.OPTIMAL,
    "AlmostSolved": SolverStatus.ALMOST_OPTIMAL,
    "PrimalInfeasible": SolverStatus.INFEASIBLE,
    "AlmostPrimalInfeasible": SolverStatus.INFEASIBLE,
    # The objective is strictly convex here, so dual infeasibility (unboundedness)
    # can only come from numerical trouble.
    "DualInfeasible": SolverStatus.NUMERICAL_ERROR,
    "AlmostDualInfeasible": SolverStatus.NUMERICAL_ERROR,
    "NumericalError": SolverStatus.NUMERICAL_ERROR,
    "InsufficientProgress": SolverStatus.NUMERICAL_ERROR,
    "Unsolved": SolverStatus.NUMERICAL_ERROR,
    "CallbackTerminated": SolverStatus.NUMERICAL_ERROR,
    "MaxIterations": SolverStatus.MAX_ITER,
    "MaxTime": SolverStatus.MAX_ITER,
}


@dataclass(frozen=True)
class ConicSolution:
    """Primal solution ``x`` (NaN-free only when ``status`` is (almost) optimal)."""

    x: np.ndarray
    status: SolverStatus
    iterations: int
    solve_time: float  # seconds, as Clarabel reports it
    z: np.ndarray  # dual variables, one per row of A (``P x + q + A^T z = 0``)


def map_status(status: object) -> SolverStatus:
    """Canonical status of a Clarabel ``SolverStatus`` (or its name)."""
    name = str(status).rsplit(".", 1)[-1]
    try:
        return _STATUS[name]
    except KeyError:
        raise SolverError(f"unknown Clarabel status {name!r}") from None


def solve_conic(
    P: sp.spmatrix,
    q: np.ndarray,
    A: sp.spmatrix,
    b: np.ndarray,
    *,
    n_zero: int,
    n_nonneg: int,
    soc_sizes: Sequence[int] = (),
    settings: dict[str, object] | None = None,
) -> ConicSolution:
    """Solve the conic QP with Clarabel; see the module docstring for the cone order.

    ``P`` must be symmetric positive semidefinite (only its upper triangle is passed).
    ``settings`` overrides Clarabel's defaults by name (``verbose`` is off by default).
    """
    n = int(np.shape(q)[0])
    m = int(np.shape(b)[0])
    cone_rows = n_zero + n_nonneg + int(sum(soc_sizes))
    if P.shape != (n, n) or A.shape != (m, n) or cone_rows != m:
        raise SolverError(
            f"inconsistent conic problem: P {P.shape}, q ({n},), A {A.shape}, b ({m},), "
            f"cones cover {cone_rows} rows"
        )
    if any(s < 1 for s in soc_sizes):
        raise SolverError("second-order cones need at least one row")
    cones: list[object] = []
    if n_zero:
        cones.append(clarabel.ZeroConeT(int(n_zero)))
    if n_nonneg:
        cones.append(clarabel.NonnegativeConeT(int(n_nonneg)))
    cones.extend(clarabel.SecondOrderConeT(int(s)) for s in soc_sizes)
    opts = _settings(settings)
    try:
        solver = clarabel.DefaultSolver(
            sp.triu(P, format="csc"),
            np.asarray(q, dtype=np.float64),
            sp.csc_matrix(A),
            np.asarray(b, dtype=np.float64),
            cones,
            opts,
        )
        sol = solver.solve()
    except (KeyboardInterrupt, SystemExit):
        raise
    except BaseException as e:  # Clarabel's Rust panics arrive as BaseException
        raise SolverError(f"Clarabel rejected the problem: {e}") from e
    status = map_status(sol.status)
    return ConicSolution(
        x=np.asarray(sol.x, dtype=np.float64),
        status=status,
        iterations=int(sol.iterations),
        solve_time=float(sol.solve_time),
        z=np.asarray(sol.z, dtype=np.float64),
    )


def _settings(overrides: dict[str, object] | None) -> clarabel.DefaultSettings:
    opts = clarabel.DefaultSettings()
    opts.verbose = False
    for key, value in (overrides or {}).items():
        if not hasattr(opts, key):
            raise SolverError(f"unknown Clarabel setting {key!r}")
        try:
            setattr(opts, key, value)
        except (TypeError, ValueError, AttributeError) as e:
            raise SolverError(f"bad value {value!r} for Clarabel setting {key!r}: {e}") from e
    return opts


# -- the decoder's projection problem through Clarabel --------------------------------


def solve_ball_projection(
    p: BallProjection,
    settings: dict[str, object] | None = None,
) -> tuple[ConicSolution, Multipliers]:
    """The BallProjection through Clarabel (cones as ``||raw_g - m_g 1|| <= r_g``, with a
    free centre ``m_g`` per centred cone; the objective as ``1/2 x^T x - c^T x``).

    Returns the solution (``x`` cut to the n variables) and its multipliers in the
    convention of :func:`common.projection.kkt_residuals`.
    """
    n, C = p.n, p.radius.size
    centred = np.isnan(p.centre)
    nq = int(centred.sum())
    mcol = n + np.cumsum(centred) - 1
    G = p.G.tocoo()
    eq = p.l == p.u
    ine = np.flatnonzero(~eq)
    n_eq = int(eq.sum())
    pos = np.empty(p.l.size, dtype=np.int64)
    pos[eq] = np.arange(n_eq)
    pos[ine] = n_eq + np.arange(ine.size)
    low = ~eq[G.row]
    # box rows the rows and cones do not already imply (margin 1e-6)
    need_hi = np.flatnonzero(p.implied_hi > p.hi - 1e-6) if p.implied_hi is not None else None
    need_lo = np.flatnonzero(p.implied_lo < p.lo + 1e-6) if p.implied_lo is not None else None
    need_hi = np.arange(n) if need_hi is None else need_hi
    need_lo = np.arange(n) if need_lo is None else need_lo
    base = n_eq + 2 * ine.size
    nb = need_hi.size + need_lo.size
    rows = [
        pos[G.row],
        ine.size + pos[G.row[low]],
        base + np.arange(need_hi.size),
        base + need_hi.size + np.arange(need_lo.size),
    ]
    cols = [G.col, G.col[low], need_hi, need_lo]
    data = [G.data, -G.data[low], np.ones(need_hi.size), -np.ones(need_lo.size)]
    b_lin = np.concatenate([p.u[eq], p.u[ine], -p.l[ine], p.hi[need_hi], -p.lo[need_lo]])
    # second-order cones (t, y): t = r_g, y_e = raw_e - centre_g
    order = np.argsort(p.cone, kind="stable")
    cone, var, val = p.cone[order], p.var[order], p.val[order]
    cnt = np.bincount(cone, minlength=C)
    start = b_lin.size + np.cumsum(cnt + 1) - (cnt + 1)
    erow = start[cone] + 1 + np.arange(cone.size) - (np.cumsum(cnt) - cnt)[cone]
    free = var >= 0
    cc = centred[cone]
    b_soc = np.zeros(int(C + cnt.sum()))
    b_soc[start - b_lin.size] = p.radius
    b_soc[erow - b_lin.size] = np.where(free, 0.0, val) - np.where(cc, 0.0, p.centre[cone])
    rows += [erow[free], erow[cc]]
    cols += [var[free], mcol[cone[cc]]]
    data += [-np.ones(int(free.sum())), np.ones(int(cc.sum()))]
    b = np.concatenate([b_lin, b_soc])
    A = sp.csc_matrix(
        (np.concatenate(data), (np.concatenate(rows), np.concatenate(cols))), shape=(b.size, n + nq)
    )
    P = sp.diags(np.r_[np.ones(n), np.zeros(nq)], format="csc")
    sol = solve_conic(
        P,
        np.r_[-p.c, np.zeros(nq)],
        A,
        b,
        n_zero=n_eq,
        n_nonneg=2 * ine.size + nb,
        soc_sizes=(cnt + 1).tolist(),
        settings=settings,
    )
    z = sol.z
    y = np.empty(p.l.size)
    y[eq] = z[:n_eq]
    y[ine] = z[n_eq : n_eq + ine.size] - z[n_eq + ine.size : base]
    lam = np.empty(p.cone.size)
    lam[order] = -z[erow]
    yb = np.zeros(n)
    yb[need_hi] += z[base : base + need_hi.size]
    yb[need_lo] -= z[base + need_hi.size : base + nb]
    mult = Multipliers(y, yb, lam)
    return ConicSolution(sol.x[:n], sol.status, sol.iterations, sol.solve_time, z), mult


def solve_ball_projection_lazily(
    p: BallProjection,
    keep: np.ndarray,
    *,
    tol: float = 1e-9,
    max_rounds: int = 8,
    settings: dict[str, object] | None = None,
) -> tuple[ConicSolution, Multipliers]:
    """Clarabel with cone generation: solve with the cones ``keep`` only, add the cones the
    answer violates by more than ``tol``, repeat. The answer of the last round meets every
    cone, so it solves the whole problem (the dropped cones get zero multipliers)."""
    keep = np.asarray(keep, dtype=bool).copy()
    for _ in range(max_rounds):
        ek = keep[p.cone]
        sub = BallProjection(
            p.c,
            p.lo,
            p.hi,
            p.G,
            p.l,
            p.u,
            (np.cumsum(keep) - 1)[p.cone[ek]],
            p.var[ek],
            p.val[ek],
            p.centre[keep],
            p.radius[keep],
            p.implied_lo,
            p.implied_hi,
        )
        sol, m = solve_ball_projection(sub, settings)
        lam = np.zeros(p.cone.size)
        lam[ek] = m.lam
        v = p.cone_vectors(np.nan_to_num(sol.x, nan=0.5))
        nv = np.sqrt(np.bincount(p.cone, weights=v * v, minlength=p.radius.size))
        more = ~keep & (nv > p.radius + tol)
        if not more.any() or sol.status not in (SolverStatus.OPTIMAL, SolverStatus.ALMOST_OPTIMAL):
            break
        keep |= more
    return sol, Multipliers(m.y, m.yb, lam)

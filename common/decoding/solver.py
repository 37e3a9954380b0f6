"""The one Clarabel adapter: the conic QP, its status, the time spent in Clarabel.

:func:`solve_conic` solves ``min 1/2 x^T P x + q^T x  s.t.  A x + s = b,  s in K``, ``K``
a product, in this order, of a zero cone (``n_zero`` rows), a non-negative cone
(``n_nonneg`` rows) and second-order cones of the given sizes (``{(t, y): ||y|| <= t}``,
``t`` first), through Clarabel's native Python API (no modelling layer). Clarabel's
status is mapped explicitly onto :class:`SolverStatus`; bad problem data or settings
raise :class:`SolverError`. No other module talks to Clarabel. :func:`solver_clock`
measures the time spent inside Clarabel's calls (for ``tde bench episode``).

:mod:`common.decoding.conic` writes the decoder's QP for it.
"""

from __future__ import annotations

import contextlib
import contextvars
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from enum import Enum
from typing import NamedTuple

import clarabel
import numpy as np
import scipy.sparse as sp

from common.errors import TdeError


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


@dataclass
class SolverClock:
    """Time spent inside Clarabel while :func:`solver_clock` is active.

    ``clarabel_s`` is the wall time of Clarabel's own calls (its constructor, which
    copies, equilibrates and analyses the KKT matrix, plus ``solve``), seconds;
    ``solve_s`` the part Clarabel reports as its ``solve_time``; ``iterations`` the
    interior-point iterations summed over ``calls`` problems. The adapter's own Python
    work (building the cones and the CSC matrices) is not counted. With ``record``,
    ``problems`` keeps every problem solved, to solve again (``tde bench episode
    --tolerances``).
    """

    calls: int = 0
    iterations: int = 0
    clarabel_s: float = 0.0
    solve_s: float = 0.0
    problems: list[ConicProblem] | None = None


class ConicProblem(NamedTuple):
    """The arguments of one :func:`solve_conic` call (see there)."""

    P: sp.spmatrix
    q: np.ndarray
    A: sp.spmatrix
    b: np.ndarray
    n_zero: int
    n_nonneg: int
    soc_sizes: tuple[int, ...]

    def solve(self, settings: dict[str, object] | None = None) -> ConicSolution:
        return solve_conic(self.P, self.q, self.A, self.b, n_zero=self.n_zero,
                           n_nonneg=self.n_nonneg, soc_sizes=self.soc_sizes, settings=settings)


_CLOCKS: contextvars.ContextVar[tuple[SolverClock, ...]] = contextvars.ContextVar(
    "tde_solver_clocks", default=()
)


@contextlib.contextmanager
def solver_clock(*, record: bool = False) -> Iterator[SolverClock]:
    """Count every :func:`solve_conic` call of this thread (or task) into a new
    :class:`SolverClock` until the block ends (``record``: keep the problems too); nested
    clocks all count. Observation only: no result depends on it."""
    clock = SolverClock(problems=[] if record else None)
    token = _CLOCKS.set((*_CLOCKS.get(), clock))
    try:
        yield clock
    finally:
        _CLOCKS.reset(token)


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
    _check_problem(P, q, A, b, n_zero=n_zero, n_nonneg=n_nonneg, soc_sizes=soc_sizes)
    cones = _cones(n_zero, n_nonneg, soc_sizes)
    opts = _settings(settings)
    try:
        data = (
            upper_csc(P),
            np.asarray(q, dtype=np.float64),
            A if sp.issparse(A) and A.format == "csc" else sp.csc_matrix(A),
            np.asarray(b, dtype=np.float64),
        )
        t0 = time.perf_counter()
        sol = clarabel.DefaultSolver(*data, cones, opts).solve()
    except (KeyboardInterrupt, SystemExit):
        raise
    except BaseException as e:  # Clarabel's Rust panics arrive as BaseException
        raise SolverError(f"Clarabel rejected the problem: {e}") from e
    elapsed = time.perf_counter() - t0
    _count(sol, elapsed, (P, q, A, b, n_zero, n_nonneg, soc_sizes))
    status = map_status(sol.status)
    return ConicSolution(
        x=np.asarray(sol.x, dtype=np.float64),
        status=status,
        iterations=int(sol.iterations),
        solve_time=float(sol.solve_time),
        z=np.asarray(sol.z, dtype=np.float64),
    )


def _check_problem(
    P: sp.spmatrix,
    q: np.ndarray,
    A: sp.spmatrix,
    b: np.ndarray,
    *,
    n_zero: int,
    n_nonneg: int,
    soc_sizes: Sequence[int],
) -> None:
    """:class:`SolverError` unless the shapes agree and the cones cover the rows of ``A``."""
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


def _cones(n_zero: int, n_nonneg: int, soc_sizes: Sequence[int]) -> list[object]:
    """Clarabel's cone list in the order of the module docstring (empty cones left out)."""
    cones: list[object] = []
    if n_zero:
        cones.append(clarabel.ZeroConeT(int(n_zero)))
    if n_nonneg:
        cones.append(clarabel.NonnegativeConeT(int(n_nonneg)))
    cones.extend(clarabel.SecondOrderConeT(int(s)) for s in soc_sizes)
    return cones


def _count(sol: object, elapsed: float, args: tuple) -> None:
    """Add one solve (``elapsed`` wall seconds in Clarabel) to every active
    :class:`SolverClock`, and the problem (``args``: :func:`solve_conic`'s ``P, q, A, b,
    n_zero, n_nonneg, soc_sizes``) to those that record."""
    P, q, A, b, n_zero, n_nonneg, soc_sizes = args
    for clock in _CLOCKS.get():
        clock.calls += 1
        clock.iterations += int(sol.iterations)
        clock.clarabel_s += elapsed
        clock.solve_s += float(sol.solve_time)
        if clock.problems is not None:
            clock.problems.append(ConicProblem(P, q, A, b, int(n_zero), int(n_nonneg),
                                               tuple(int(k) for k in soc_sizes)))


def upper_csc(P: sp.spmatrix) -> sp.csc_matrix:
    """The upper triangle of ``P`` in CSC form (``P`` itself when it is one already)."""
    if sp.issparse(P) and P.format == "csc" and P.has_sorted_indices:
        col = np.repeat(np.arange(P.shape[1]), np.diff(P.indptr))
        if np.all(P.indices <= col):
            return P
    return sp.triu(P, format="csc")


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

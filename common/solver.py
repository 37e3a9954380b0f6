"""Solvers: the one Clarabel adapter, and the decoder's projection problem.

:func:`solve_conic` solves ``min 1/2 x^T P x + q^T x  s.t.  A x + s = b,  s in K``, ``K``
a product, in this order, of a zero cone (``n_zero`` rows), a non-negative cone
(``n_nonneg`` rows) and second-order cones of the given sizes (``{(t, y): ||y|| <= t}``,
``t`` first), through Clarabel's native Python API (no modelling layer). Clarabel's
status is mapped explicitly onto :class:`SolverStatus`; bad problem data or settings
raise :class:`SolverError`. No other module talks to Clarabel.

:class:`BallProjection` is the decoder's problem, the projection of a point onto
slabs ``l <= G x <= u``, a box and balls ``||v_g(x)|| <= r_g`` (centred or not), with
three ways to solve it: :func:`project_affine` (equalities only, closed form),
:func:`active_set_newton` (KKT equations of a guessed active set, Newton's method)
and :func:`solve_ball_projection` / :func:`solve_ball_projection_lazily` (Clarabel).
:func:`kkt_residuals` certifies any answer, whichever method produced it.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

import clarabel
import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as spla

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


# -- projections onto slabs, a box and balls (the decoder's QP) ----------------------

_DENSE_MAX = 900  # factor densely up to this many unknowns, sparse LU beyond
_DENSE_KKT_MAX = 400  # dense LU of the active-set KKT matrix up to this size
_REG = 1e-10  # static regularisation of G G^T in the affine projection


@dataclass(frozen=True, eq=False)
class BallProjection:
    """``min 1/2 ||x - c||^2`` s.t. ``l <= G x <= u``, ``lo <= x <= hi``, ``||v_g(x)|| <= r_g``.

    Cone ``g`` has the entries ``e`` with ``cone[e] == g``: ``raw_e = x[var[e]]`` (or the
    constant ``val[e]`` when ``var[e] < 0``) and ``v_e = raw_e - centre_g``, where
    ``centre_g = centre[g]``, or the mean of the cone's ``raw`` when ``centre[g]`` is NaN
    (a centred cone). Rows with ``l == u`` are equalities. ``implied_lo`` / ``implied_hi``
    (optional): bounds on ``x`` that the rows and cones imply; Clarabel then leaves out
    the box rows they make redundant.
    """

    c: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    G: sp.csr_matrix
    l: np.ndarray
    u: np.ndarray
    cone: np.ndarray
    var: np.ndarray
    val: np.ndarray
    centre: np.ndarray
    radius: np.ndarray
    implied_lo: np.ndarray | None = None
    implied_hi: np.ndarray | None = None

    @property
    def n(self) -> int:
        return int(self.c.size)

    @property
    def size(self) -> np.ndarray:
        return np.bincount(self.cone, minlength=self.radius.size)

    def cone_vectors(self, x: np.ndarray) -> np.ndarray:
        """``v_e`` for every cone entry at ``x``."""
        raw = np.where(self.var >= 0, x[np.maximum(self.var, 0)], self.val) if x.size else self.val
        own = np.bincount(self.cone, weights=raw, minlength=self.radius.size) / np.maximum(
            self.size, 1
        )
        centre = np.where(np.isnan(self.centre), own, self.centre)
        return raw - centre[self.cone]

    def cone_transpose(self, s: np.ndarray) -> np.ndarray:
        """``sum_g D_g^T s_g``: the adjoint of ``x -> v(x)`` applied to entry values ``s``."""
        C = self.radius.size
        mean = np.bincount(self.cone, weights=s, minlength=C) / np.maximum(self.size, 1)
        s = s - np.where(np.isnan(self.centre), mean, 0.0)[self.cone]
        live = self.var >= 0
        return np.bincount(self.var[live], weights=s[live], minlength=self.n)


@dataclass(frozen=True)
class Multipliers:
    """Row (``y``), box (``yb``) and cone-entry (``lam``) multipliers of a BallProjection."""

    y: np.ndarray
    yb: np.ndarray
    lam: np.ndarray


def kkt_residuals(
    p: BallProjection, x: np.ndarray, m: Multipliers
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-row, per-variable and per-cone KKT residuals of ``(x, m)`` (all >= 0).

    Rows and box: violation and complementarity ``|y| * distance to the bound its sign
    names``; variables also carry stationarity ``x - c + G^T y + yb + D^T lam``; cones:
    violation, ``lam_g`` not a non-negative multiple ``mu v_g`` and ``mu (||v|| - r)``.
    """
    gx = p.G @ x
    row = np.maximum.reduce(
        [gx - p.u, p.l - gx, np.abs(m.y) * np.abs(gx - np.where(m.y > 0, p.u, p.l)) * (p.l < p.u)]
    )
    stat = x - p.c + p.G.T @ m.y + m.yb + p.cone_transpose(m.lam)
    box = np.maximum.reduce(
        [
            x - p.hi,
            p.lo - x,
            np.abs(stat),
            np.abs(m.yb) * np.abs(x - np.where(m.yb > 0, p.hi, p.lo)),
        ]
    )
    C = p.radius.size
    v = p.cone_vectors(x)
    nv = np.sqrt(np.bincount(p.cone, weights=v * v, minlength=C))
    mu = np.maximum(np.bincount(p.cone, weights=m.lam * v, minlength=C), 0.0) / np.maximum(
        nv * nv, 1e-300
    )
    off = np.sqrt(np.bincount(p.cone, weights=(m.lam - mu[p.cone] * v) ** 2, minlength=C))
    off = np.where(p.radius <= 1e-12, 0.0, off)
    cone = np.maximum.reduce([nv - p.radius, off, mu * np.abs(nv - p.radius)])
    return row, box, cone


def project_affine(G: sp.csr_matrix, t: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-norm projection of ``c`` onto ``{x: G x = t}``: ``x = c - G^T (G G^T)^+ (G c - t)``.

    Returns ``(x, w)``, ``w`` the row multipliers (``x = c - G^T w``). Rank-safe:
    ``G G^T + 1e-10 I`` is factorised and the solve refined twice, which converges to
    the pseudo-inverse solution when the system is consistent.
    """
    rhs = G @ c - t
    if rhs.size == 0:
        return c.copy(), np.zeros(0)
    if G.shape[0] <= _DENSE_MAX:
        Gd = G.toarray()
        K = Gd @ Gd.T
        factor = scipy.linalg.cho_factor(K + _REG * np.eye(K.shape[0]), check_finite=False)

        def solve(r: np.ndarray) -> np.ndarray:
            return scipy.linalg.cho_solve(factor, r, check_finite=False)
    else:
        K = (G @ G.T).tocsc()
        solve = spla.splu(
            K + _REG * sp.identity(K.shape[0], format="csc"), permc_spec="MMD_AT_PLUS_A"
        ).solve
    w = solve(rhs)
    for _ in range(2):
        r = rhs - K @ w
        if np.max(np.abs(r)) < 1e-15:
            break
        w += solve(r)
    return c - G.T @ w, w


@dataclass(frozen=True)
class ActiveSet:
    """Which constraints hold with equality: rows (2 equality, 1 upper, -1 lower, 0 not),
    box (1 at hi, -1 at lo, 0 free) and cones (on the sphere)."""

    rows: np.ndarray
    box: np.ndarray
    cones: np.ndarray

    @staticmethod
    def violated(p: BallProjection, x: np.ndarray, slack: float = 0.0) -> ActiveSet:
        """The constraints violated (or within ``slack`` of their bound) at ``x``."""
        gx = p.G @ x
        rows = np.where(
            p.l == p.u, 2, np.where(gx >= p.u - slack, 1, np.where(gx <= p.l + slack, -1, 0))
        )
        box = np.where(x >= p.hi - slack, 1, np.where(x <= p.lo + slack, -1, 0))
        v = p.cone_vectors(x)
        nv = np.sqrt(np.bincount(p.cone, weights=v * v, minlength=p.radius.size))
        return ActiveSet(rows.astype(np.int8), box.astype(np.int8), nv >= p.radius - slack)


@dataclass(frozen=True)
class ActiveSetResult:
    x: np.ndarray
    multipliers: Multipliers
    active: ActiveSet
    settled: bool  # the active set stopped changing
    rounds: int


def active_set_newton(
    p: BallProjection, x0: np.ndarray, active: ActiveSet, *, max_rounds: int = 4, tol: float = 1e-10
) -> ActiveSetResult:
    """Primal-dual active-set method on the BallProjection, from the guess ``active``.

    Each round solves the KKT equations with the active constraints as equalities
    (cones as ``||v_g||^2 = r_g^2``) by Newton's method on a regularised sparse KKT
    matrix, then drops constraints whose multiplier has the wrong sign and adds the
    violated ones. Fast when the guess is nearly right (a warm start, or polishing a
    Clarabel solution); the caller certifies the result with :func:`kkt_residuals`.
    """
    x = np.clip(x0, p.lo, p.hi)
    m = Multipliers(np.zeros(p.l.size), np.zeros(p.n), np.zeros(p.cone.size))
    for k in range(1, max_rounds + 1):
        try:
            x, m, converged = _kkt_newton(p, x, active)
        except (RuntimeError, np.linalg.LinAlgError):  # singular: a hopeless guess
            return ActiveSetResult(x, m, active, False, k)
        if not converged:  # degenerate (dependent active constraints): give up early
            return ActiveSetResult(x, m, active, False, k)
        nxt = _update_active(p, x, m, active, tol)
        if all(
            np.array_equal(a, b)
            for a, b in zip(
                (nxt.rows, nxt.box, nxt.cones), (active.rows, active.box, active.cones), strict=True
            )
        ):
            return ActiveSetResult(x, m, active, True, k)
        active = nxt
    return ActiveSetResult(x, m, active, False, max_rounds)


def _update_active(
    p: BallProjection, x: np.ndarray, m: Multipliers, a: ActiveSet, tol: float
) -> ActiveSet:
    gx = p.G @ x
    rows = a.rows.copy()
    rows[(rows == 1) & (m.y < -tol)] = 0
    rows[(rows == -1) & (m.y > tol)] = 0
    rows[(rows == 0) & (gx > p.u + tol)] = 1
    rows[(rows == 0) & (gx < p.l - tol)] = -1
    box = a.box.copy()
    box[(box == 1) & (m.yb < -tol)] = 0
    box[(box == -1) & (m.yb > tol)] = 0
    box[(box == 0) & (x > p.hi + tol)] = 1
    box[(box == 0) & (x < p.lo - tol)] = -1
    v = p.cone_vectors(x)
    C = p.radius.size
    nv = np.sqrt(np.bincount(p.cone, weights=v * v, minlength=C))
    mu = np.bincount(p.cone, weights=m.lam * v, minlength=C) / np.maximum(nv * nv, 1e-300)
    cones = (a.cones & (mu >= -tol)) | (~a.cones & (nv > p.radius + tol))
    return ActiveSet(rows, box, cones)


def _kkt_newton(
    p: BallProjection, x: np.ndarray, a: ActiveSet, iters: int = 8
) -> tuple[np.ndarray, Multipliers, bool]:
    """Newton's method on the KKT equations of one active set (variables at box bounds
    fixed); returns ``x``, the multipliers (box ones from stationarity), convergence."""
    x = x.copy()
    at_hi, at_lo = a.box == 1, a.box == -1
    x[at_hi], x[at_lo] = p.hi[at_hi], p.lo[at_lo]
    free = a.box == 0
    fidx = np.flatnonzero(free)
    nf = fidx.size
    G = p.G.toarray() if p.n + p.l.size <= 2 * _DENSE_KKT_MAX else p.G
    GF = G[:, fidx]
    has_free = (
        (GF != 0).any(axis=1) if isinstance(GF, np.ndarray) else np.diff(GF.tocsr().indptr) > 0
    )
    rows = np.flatnonzero((a.rows != 0) & np.asarray(has_free).ravel())
    t = np.where(a.rows[rows] == -1, p.l[rows], p.u[rows])
    GS, GSF = G[rows], GF[rows]
    free_e = (p.var >= 0) & free[np.maximum(p.var, 0)]
    C = p.radius.size
    cones = np.flatnonzero(a.cones & (np.bincount(p.cone, weights=free_e, minlength=C) > 0))
    on = np.zeros(C, dtype=bool)
    on[cones] = True
    ent = free_e & on[p.cone]
    ec, ev = _renumber(cones, C)[p.cone[ent]], _renumber(fidx, p.n)[p.var[ent]]
    weight = np.where(np.isnan(p.centre[cones]), 1.0 / p.size[cones], 0.0)
    small = nf + rows.size + cones.size <= _DENSE_KKT_MAX and isinstance(G, np.ndarray)
    G_op = GSF if small or not isinstance(GSF, np.ndarray) else sp.csr_matrix(GSF)
    y, mu = np.zeros(rows.size), np.zeros(cones.size)
    converged = False
    for _ in range(iters):
        v = p.cone_vectors(x)
        Phi = _dense_or_sparse((v[ent], (ev, ec)), (nf, cones.size), small)
        r1 = (x - p.c)[fidx] + G_op.T @ y + Phi @ mu
        r2 = GS @ x - t
        r3 = 0.5 * (np.bincount(p.cone, weights=v * v, minlength=C)[cones] - p.radius[cones] ** 2)
        res = max(_amax(r1), _amax(r2), _amax(r3))
        converged = res < 1e-13
        if converged or not np.isfinite(res) or res > 1e6:
            break
        # H = I + sum_g mu_g D_g^T D_g: diagonal, minus mu_g / N_g 1 1^T for centred cones
        U = _dense_or_sparse((np.ones(ev.size), (ev, ec)), (nf, cones.size), small)
        diag = 1.0 + np.bincount(ev, weights=mu[ec], minlength=nf)
        d = _solve_kkt(diag, U, mu * weight, G_op, Phi, np.concatenate([r1, r2, r3]), small)
        x[fidx] -= d[:nf]
        y -= d[nf : nf + rows.size]
        mu -= d[nf + rows.size :]
    v = p.cone_vectors(x)
    lam = np.zeros(p.cone.size)
    live = on[p.cone]
    lam[live] = mu[_renumber(cones, C)[p.cone[live]]] * v[live]
    y_full = np.zeros(p.l.size)
    y_full[rows] = y
    stat = x - p.c + p.G.T @ y_full + p.cone_transpose(lam)
    return x, Multipliers(y_full, np.where(free, 0.0, -stat), lam), converged


def _renumber(idx: np.ndarray, n: int) -> np.ndarray:
    r = np.full(n, -1)
    r[idx] = np.arange(idx.size)
    return r


def _dense_or_sparse(coo, shape, dense: bool):
    if dense:
        out = np.zeros(shape)
        out[coo[1][0], coo[1][1]] = coo[0]
        return out
    return sp.csr_matrix(coo, shape=shape)


def _solve_kkt(diag, U, w, G, Phi, rhs, dense: bool) -> np.ndarray:
    """Solve ``[[H, M^T], [M, 0]] d = rhs``, ``H = diag(diag) - U diag(w) U^T``,
    ``M = [G; Phi^T]``, through the regularised matrix (``-1e-12`` on the constraint
    block) with iterative refinement."""
    nf = diag.size
    if dense:
        H = np.diag(diag) - (U * w) @ U.T
        M = np.vstack([G, Phi.T])
        K0 = np.block([[H, M.T], [M, np.zeros((M.shape[0], M.shape[0]))]])
        reg = np.diag(np.r_[np.zeros(nf), np.full(M.shape[0], 1e-12)])
        with warnings.catch_warnings():  # a singular guess shows up as a non-finite step
            warnings.simplefilter("ignore", scipy.linalg.LinAlgWarning)
            lu = scipy.linalg.lu_factor(K0 - reg, check_finite=False)

        def solve(r):
            return scipy.linalg.lu_solve(lu, r, check_finite=False)
    else:
        H = sp.diags(diag) - U @ sp.diags(w) @ U.T
        M = sp.vstack([G, Phi.T], format="csr")
        K0 = sp.bmat([[H, M.T], [M, None]], format="csc")
        m = M.shape[0]
        reg = sp.diags(np.r_[np.zeros(nf), np.full(m, -1e-12)], format="csc")
        solve = spla.splu(sp.csc_matrix(K0 + reg), permc_spec="MMD_AT_PLUS_A").solve
    if K0.shape[0] == 0:
        return np.zeros(0)
    d = solve(rhs)
    for _ in range(3):
        r = rhs - K0 @ d
        if _amax(r) < 1e-15:
            break
        d += solve(r)
    return d


def _amax(a: np.ndarray) -> float:
    return float(np.max(np.abs(a))) if a.size else 0.0


def solve_ball_projection(
    p: BallProjection,
    settings: dict[str, object] | None = None,
) -> tuple[ConicSolution, Multipliers]:
    """The BallProjection through Clarabel (cones as ``||raw_g - m_g 1|| <= r_g``, with a
    free centre ``m_g`` per centred cone; the objective as ``1/2 x^T x - c^T x``).

    Returns the solution (``x`` cut to the n variables) and its multipliers in the
    convention of :func:`kkt_residuals`.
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

"""The active-set Newton method on a :class:`common.decoding.projection.BallProjection`.

The projection is one component of Eq. (decod_paper) over the sets of
Eq. (constraints_abstraction); units as there: map values in [0, 1], radii in value units.

Each round solves the KKT equations of a guessed active set (rows and box bounds as
equalities, cones as ``||v_g||^2 = r_g^2``) by Newton's method, then drops constraints
with a wrong-sign multiplier and adds the violated ones. Fast when the guess is nearly
right; the caller certifies the answer with :func:`common.decoding.projection.kkt_residuals`.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from common.decoding.projection import ActiveSet, BallProjection, Multipliers

_DENSE_KKT_MAX = 400  # dense LU of the active-set KKT matrix up to this size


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

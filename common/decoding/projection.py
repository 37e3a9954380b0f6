"""The decoder's projection problem and its optimality certificate.

:class:`BallProjection` is the QP left after the decoder's deductions, the projection of
a point onto slabs ``l <= G x <= u`` (the compressed cells' mean rows,
Eq. (constraints_abstraction)), a box and balls ``||v_g(x)|| <= r_g`` (the variance
bounds, centred at ``o_i`` in exact mode or at the group's own mean when quantised).
:func:`kkt_residuals` certifies an answer whichever method produced it;
:func:`project_affine` is the closed-form solution when only equalities are active;
:class:`ActiveSet` names which constraints hold with equality (a guess for
:func:`common.decoding.newton.active_set_newton`). Clarabel lives in :mod:`common.decoding.solver`
and :mod:`common.decoding.conic`.
Units: map values in [0, 1]; radii in value units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as spla

_DENSE_MAX = 900  # factor densely up to this many unknowns, sparse LU beyond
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
    # mu = <lam, v> / ||v||^2; at the centre (||v|| ~ 0, deep inside a ball) the ratio is
    # rounding noise and lam itself must vanish, which ``off`` then checks
    mu = np.where(
        nv > 1e-12,
        np.maximum(np.bincount(p.cone, weights=m.lam * v, minlength=C), 0.0)
        / np.maximum(nv * nv, 1e-300),
        0.0,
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

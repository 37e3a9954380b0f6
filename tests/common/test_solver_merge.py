"""Clarabel on the merged problem (one unknown per class of interchangeable variables,
:func:`common.decoding.conic.symmetry_classes`) against the plain formulation: hand-worked
cases and the decoder's own quantised components."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from common.decoding import (
    CLARABEL_SETTINGS,
    BallProjection,
    Multipliers,
    SolverStatus,
    clarabel_calls,
    decode,
    kkt_residuals,
)
from common.decoding.conic import solve_ball_projection, symmetry_classes
from tests.reference_decoder import make_case

OK = (SolverStatus.OPTIMAL, SolverStatus.ALMOST_OPTIMAL)


def four_cells(radius: float, hi3: float = 1.0) -> BallProjection:
    """Group A = cells 0-3, mean exactly 0.6, a centred cone of ``radius``; group B =
    cells 0-1, mean in [0.7, 0.9]; the box [0, 1] (cell 3's upper bound ``hi3``)."""
    return BallProjection(
        c=np.full(4, 0.5), lo=np.zeros(4), hi=np.array([1.0, 1.0, 1.0, hi3]),
        G=sp.csr_matrix([[0.25, 0.25, 0.25, 0.25], [0.5, 0.5, 0.0, 0.0]]),
        l=np.array([0.6, 0.7]), u=np.array([0.6, 0.9]),
        cone=np.zeros(4, dtype=int), var=np.arange(4), val=np.zeros(4),
        centre=np.array([np.nan]), radius=np.array([radius]))


def test_classes_are_the_cells_with_the_same_rows_cones_and_bounds() -> None:
    cls, w = symmetry_classes(four_cells(0.3))
    assert cls[0] == cls[1] and cls[2] == cls[3] and cls[0] != cls[2]
    assert sorted(w.tolist()) == [2, 2]
    cls, w = symmetry_classes(four_cells(0.3, hi3=0.9))  # a different bound splits 2 and 3
    assert len(set(cls.tolist())) == 3 and sorted(w.tolist()) == [1, 1, 2]


@pytest.mark.parametrize("merge", [True, False])
def test_hand_worked_case(merge: bool) -> None:
    """By symmetry x = (a, a, b, b) with a + b = 1.2 and a >= 0.7: the nearest to 1/2 is
    a = 0.7, b = 0.5 (the centred norm is 2 * 0.1 = 0.2 < 0.3, the cone is slack); the
    row multipliers from x - 1/2 + G^T y = 0: y_A = 0, y_B = -0.4 (B at its lower end)."""
    p = four_cells(0.3)
    sol, m = solve_ball_projection(p, CLARABEL_SETTINGS, merge=merge)
    assert sol.status is SolverStatus.OPTIMAL
    np.testing.assert_allclose(sol.x, [0.7, 0.7, 0.5, 0.5], atol=1e-7)
    np.testing.assert_allclose(m.y, [0.0, -0.4], atol=1e-6)
    assert max(float(r.max()) for r in kkt_residuals(p, sol.x, m)) < 1e-6


def test_hand_worked_case_with_the_cone_binding() -> None:
    """Radius 0 makes group A constant, its mean makes it 0.6, and B's interval is
    widened to [0.6, 0.9] so that this is feasible: x = 0.6 everywhere, the cone binding."""
    q = four_cells(0.0)
    p = BallProjection(q.c, q.lo, q.hi, q.G, np.array([0.6, 0.6]), np.array([0.6, 0.9]),
                       q.cone, q.var, q.val, q.centre, q.radius)
    for merge in (True, False):
        sol, _ = solve_ball_projection(p, CLARABEL_SETTINGS, merge=merge)
        assert sol.status in OK
        np.testing.assert_allclose(sol.x, [0.6] * 4, atol=1e-6)


@pytest.mark.parametrize("seed", [0, 3])
def test_merged_and_plain_formulations_agree_on_decoder_components(seed) -> None:
    """Every quantised component the decoder sends to Clarabel in a random case: the
    merged problem has fewer unknowns and the same answer (to Clarabel's accuracy), and
    its multipliers, mapped back, certify it as well as the plain ones do."""
    case = make_case(seed, observe=2, steps=8, quantum=1 / 255, var_quantum=0.25 / 255)
    with clarabel_calls() as calls:
        decode(case.cs)
    seen: list[BallProjection] = [p for p, _x, _s in calls]
    assert seen
    merged_smaller = 0
    for p in seen:
        _, w = symmetry_classes(p)
        merged_smaller += w.size < p.n
        a, ma = solve_ball_projection(p, CLARABEL_SETTINGS, merge=True)
        b, mb = solve_ball_projection(p, CLARABEL_SETTINGS, merge=False)
        assert a.status in OK and b.status in OK
        np.testing.assert_allclose(a.x, b.x, atol=1e-5)
        obj_a, obj_b = (0.5 * float(np.sum((x - p.c) ** 2)) for x in (a.x, b.x))
        assert abs(obj_a - obj_b) < 1e-8
        row_a, box_a, _ = kkt_residuals(p, a.x, ma)
        row_b, box_b, _ = kkt_residuals(p, b.x, mb)
        assert row_a.max(initial=0.0) < 1e-6 and box_a.max(initial=0.0) < 1e-6
        assert row_b.max(initial=0.0) < 1e-6 and box_b.max(initial=0.0) < 1e-6
    assert merged_smaller > 0  # the case has interchangeable cells to merge


def test_certificate_at_the_centre_of_a_ball_ignores_rounding_noise() -> None:
    """x = 0.6 everywhere (rows: y_A = -0.4 from x - 1/2 + G^T y = 0, B slack), the cone
    slack with ||v|| ~ 1e-16 and a multiplier of the same size: a KKT point. The ratio
    <lam, v> / ||v||^2 is noise there (here 1); it must not make mu |  ||v|| - r | = 0.3."""
    q = four_cells(0.3)
    p = BallProjection(q.c, q.lo, q.hi, q.G, np.array([0.6, 0.6]), np.array([0.6, 0.9]),
                       q.cone, q.var, q.val, q.centre, q.radius)
    x = np.array([0.6 + 2.2e-16, 0.6, 0.6, 0.6])
    v = p.cone_vectors(x)
    assert 0 < np.linalg.norm(v) < 1e-15
    m = Multipliers(np.array([-0.4, 0.0]), np.zeros(4), v.copy())
    assert max(float(r.max()) for r in kkt_residuals(p, x, m)) < 1e-14


def test_direct_csc_is_scipys_canonical_form_and_triu_is_kept_when_needed():
    """The adapter's CSC builder gives exactly what scipy's COO conversion gives (same
    indptr, sorted indices, data), and the upper-triangle shortcut only passes matrices
    that are already upper triangular."""
    from common.decoding.conic import csc_from_entries
    from common.decoding.solver import upper_csc

    rng = np.random.default_rng(7)
    flat = rng.choice(40 * 30, size=300, replace=False)
    rows, cols = flat // 30, flat % 30
    data = rng.normal(size=300)
    ours = csc_from_entries(rows, cols, data, (40, 30))
    ref = sp.csc_matrix((data, (rows, cols)), shape=(40, 30))
    assert np.array_equal(ours.indptr, ref.indptr)
    assert np.array_equal(ours.indices, ref.indices)
    assert np.array_equal(ours.data, ref.data)
    full = sp.csc_matrix(np.array([[2.0, 1.0], [1.0, 3.0]]))
    assert upper_csc(full).toarray().tolist() == [[2.0, 1.0], [0.0, 3.0]]
    upper = sp.csc_matrix(np.array([[2.0, 1.0], [0.0, 3.0]]))
    assert upper_csc(upper) is upper

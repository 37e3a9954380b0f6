"""The decoder, Eq. (decod_paper): hand-worked cases, certificates, the slow reference."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from common.constraints import Abstraction, ConstraintSet
from common.decoding import (
    ActiveSet,
    BallProjection,
    DecodeError,
    DecodeStatus,
    IncrementalDecoder,
    Multipliers,
    SolverError,
    SolverStatus,
    active_set_newton,
    decode,
    kkt_residuals,
)
from common.decoding.conic import solve_ball_projection
from common.decoding.projection import project_affine
from common.decoding.solver import map_status, solve_conic
from tests.reference_decoder import make_case, max_violation, objective, reference_decode

OK = (DecodeStatus.OPTIMAL, DecodeStatus.ALMOST_OPTIMAL)


def group(cells, mean, var=None, *, mean_tol=0.0, var_tol=0.0) -> Abstraction:
    """One abstraction with a single compressed cell over ``cells``."""
    cells = np.asarray(cells)
    return Abstraction(theta=0, cells=cells, group=np.zeros(cells.size, dtype=int),
                       mean=[mean], variance=None if var is None else [var],
                       mean_tol=mean_tol, var_tol=var_tol)


def constraint_set(n: int, *abstractions: Abstraction) -> ConstraintSet:
    cs = ConstraintSet(n)
    for ab in abstractions:
        cs.add(ab)
    return cs


# -- hand-worked cases ------------------------------------------------------------


def test_no_information_gives_one_half_and_observations_are_kept() -> None:
    cs = ConstraintSet(6)
    cs.observe_exact(np.array([1, 4]), np.array([0.2, 1.0]))
    r = decode(cs)
    assert r.status is DecodeStatus.OPTIMAL
    np.testing.assert_array_equal(r.xhat, [0.5, 0.2, 0.5, 0.5, 1.0, 0.5])


def test_zero_variance_group_is_constant() -> None:
    r = decode(constraint_set(5, group([0, 1, 2, 3], 0.3, 0.0)))
    np.testing.assert_allclose(r.xhat, [0.3, 0.3, 0.3, 0.3, 0.5], atol=1e-15)
    assert r.n_components == 0 and r.n_solver_calls == 0


def test_one_free_cell_left_is_deduced() -> None:
    # cells 0, 1 observed; the mean 0.4 of {0, 1, 2} pins x_2 = 3 * 0.4 - 0.1 - 0.3
    cs = constraint_set(4, group([0, 1, 2], 0.4, 0.2))
    cs.observe_exact(np.array([0, 1]), np.array([0.1, 0.3]))
    r = decode(cs)
    np.testing.assert_allclose(r.xhat, [0.1, 0.3, 0.8, 0.5], atol=1e-14)
    assert r.n_components == 0


def test_projection_spreads_the_mean_evenly() -> None:
    # min ||x - 1/2||^2 with mean 0.3 over 4 cells: all 0.3 (the minimum-norm projection)
    r = decode(constraint_set(4, group([0, 1, 2, 3], 0.3, 0.05)))
    np.testing.assert_allclose(r.xhat, 0.3, atol=1e-12)
    assert r.n_fast_path == 1 and r.n_solver_calls == 0


def test_active_variance_bound_hand_worked() -> None:
    """a + b = 1 (mean 0.5), b + c = 1.4 (mean 0.7), (a-.5)^2 + (b-.5)^2 <= 2 * 0.01.

    Without the variance bound the optimum is b = 19/30, a = 11/30, c = 23/30, whose
    spread 2 (2/15)^2 exceeds 0.02; the objective 6b - 3.8 still falls at b = 0.6 (the
    bound), so a = 0.4, b = 0.6, c = 0.8.
    """
    cs = constraint_set(3, group([0, 1], 0.5, 0.01), group([1, 2], 0.7))
    r = decode(cs)
    assert r.status in OK
    np.testing.assert_allclose(r.xhat, [0.4, 0.6, 0.8], atol=1e-7)


def test_quantised_interval_means_hand_worked() -> None:
    # |mean - 0.2| <= 0.05 over two cells: the closest point to 1/2 has mean 0.25
    cs = constraint_set(2, group([0, 1], 0.2, mean_tol=0.05))
    r = decode(cs)
    np.testing.assert_allclose(r.xhat, [0.25, 0.25], atol=1e-8)


def test_box_is_respected() -> None:
    # mean 0.9 of {0, 1} and mean 0.55 of {1, 2}: the projection alone puts x_1 above 1
    cs = constraint_set(3, group([0, 1], 0.9), group([1, 2], 0.55))
    r = decode(cs)
    assert r.status in OK
    assert max_violation(cs, r.xhat) < 1e-9
    x_ref, _ = reference_decode(cs)
    np.testing.assert_allclose(r.xhat, x_ref, atol=1e-6)


# -- infeasible input -------------------------------------------------------------


def test_contradicting_means_are_infeasible() -> None:
    cs = constraint_set(4, group([0, 1], 0.2, 0.01), group([0, 1], 0.6, 0.01))
    r = decode(cs)
    assert r.status is DecodeStatus.INFEASIBLE
    assert r.messages and np.all(np.isfinite(r.xhat))


def test_zero_variance_against_an_observation_is_infeasible() -> None:
    cs = constraint_set(3, group([0, 1, 2], 0.5, 0.0))
    cs.observe_exact(np.array([1]), np.array([0.9]))
    r = decode(cs)
    assert r.status is DecodeStatus.INFEASIBLE
    assert any("pinned" in m for m in r.messages)


def test_infeasibility_only_the_solver_can_see_is_reported() -> None:
    # a + b = 1 and a + b + c = 2.7 need c = 1.7 > 1: no deduction finds it, Clarabel does
    cs = constraint_set(3, group([0, 1], 0.5), group([0, 1, 2], 0.9))
    r = decode(cs)
    assert r.status is DecodeStatus.INFEASIBLE
    assert any("component" in m for m in r.messages)


def test_malformed_data_is_a_typed_error() -> None:
    fine = group([0, 1], 0.5, 0.1)
    for bad in (group([0, 1], float("nan"), 0.1), group([0, 1], 0.5, -0.1),
                group([0, 1], 0.5, 0.1, mean_tol=-1.0), group([0, 1], 0.5, float("inf"))):
        with pytest.raises(DecodeError, match=r"abstraction #1 \(sender -1"):
            decode(constraint_set(2, fine, bad))
    cs = ConstraintSet(3)
    cs.observe_exact(np.array([2]), np.array([1.5]))
    r = decode(cs)
    assert r.status is DecodeStatus.INFEASIBLE and "outside [0, 1]" in r.messages[0]


# -- against the slow reference on seeded cases -------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_exact_mode_agrees_with_the_reference(seed: int) -> None:
    case = make_case(seed, observe=2, steps=8)
    r = decode(case.cs)
    x_ref, status = reference_decode(case.cs)
    assert max_violation(case.cs, case.truth) < 1e-12  # data generated from a true map
    assert r.status in OK
    assert max_violation(case.cs, r.xhat) < 1e-9
    assert objective(r.xhat) <= objective(x_ref) + 1e-7
    assert status.startswith("optimal")  # tight tolerances: "optimal_inaccurate" at best
    np.testing.assert_allclose(r.xhat, x_ref, atol=1e-6)


def test_degenerate_case_beats_an_inaccurate_reference(monkeypatch: pytest.MonkeyPatch) -> None:
    """Seed 5 has no strictly feasible point; the direct model stalls slightly infeasible
    (6e-10) and 3e-6 away. Ours is feasible to 1e-11 and not worse. Such optima are flat
    to ~1e-10 in the objective over ~1e-6 in x: tightening Clarabel further moves ours
    by about 1e-6 without a better objective."""
    case = make_case(5, observe=2, steps=8)
    r = decode(case.cs)
    x_ref, _ = reference_decode(case.cs)
    assert max_violation(case.cs, r.xhat) < 1e-11 < max_violation(case.cs, x_ref)
    assert objective(r.xhat) <= objective(x_ref) + 1e-8
    np.testing.assert_allclose(r.xhat, x_ref, atol=1e-5)
    tighter = {"tol_gap_abs": 1e-13, "tol_gap_rel": 1e-13, "tol_feas": 1e-13, "max_iter": 1000}
    monkeypatch.setattr("common.decoding.decoder.CLARABEL_SETTINGS", tighter)
    r_tight = decode(case.cs)
    assert max_violation(case.cs, r_tight.xhat) < 1e-11
    assert objective(r.xhat) <= objective(r_tight.xhat) + 1e-9
    np.testing.assert_allclose(r_tight.xhat, r.xhat, atol=3e-6)


@pytest.mark.parametrize("seed", [0, 4])
def test_quantised_mode_is_feasible_and_agrees(seed: int) -> None:
    case = make_case(seed, observe=2, steps=8, quantum=1 / 4095, var_quantum=0.25 / 4095)
    assert max_violation(case.cs, case.truth) <= 0.0  # the relaxation keeps the truth
    r = decode(case.cs)
    assert r.status in OK
    assert max_violation(case.cs, r.xhat) < 1e-9
    x_ref, _ = reference_decode(case.cs)
    assert objective(r.xhat) <= objective(x_ref) + 1e-7
    np.testing.assert_allclose(r.xhat, x_ref, atol=1e-6)


def test_without_variance_only_means_count() -> None:
    case = make_case(2, observe=1, steps=6, variance=False)
    r = decode(case.cs)
    x_ref, _ = reference_decode(case.cs)
    assert r.n_solver_calls == 0  # a projection onto equalities and the box
    np.testing.assert_allclose(r.xhat, x_ref, atol=1e-6)


# -- the fast path and its certificate ------------------------------------------------


def test_fast_path_is_taken_and_satisfies_kkt() -> None:
    """Overlapping groups with loose variances: the projection is optimal. Checked
    independently: feasible, and x - 1/2 lies in the row space of the active means."""
    rng = np.random.default_rng(3)
    n = 30
    truth = rng.uniform(0.3, 0.7, n)
    cs = ConstraintSet(n)
    for start in range(0, 24, 3):
        cells = np.arange(start, start + 6)
        cs.add(group(cells, truth[cells].mean(), 0.2))
    r = decode(cs)
    assert r.n_fast_path == r.n_components == 1 and r.n_solver_calls == 0
    assert max_violation(cs, r.xhat) < 1e-12
    A = sp.vstack([sp.csr_matrix(np.isin(np.arange(n), ab.cells).astype(float) / ab.cells.size)
                   for ab in cs.abstractions]).toarray()
    touched = A.any(axis=0)
    lam, *_ = np.linalg.lstsq(A[:, touched].T, 0.5 - r.xhat[touched], rcond=None)
    np.testing.assert_allclose(A[:, touched].T @ lam, 0.5 - r.xhat[touched], atol=1e-12)


# -- the incremental decoder --------------------------------------------------------


@pytest.mark.parametrize("quantum", [0.0, 1 / 4095])
def test_decode_with_equals_decode_of_the_extended_set(quantum: float) -> None:
    case = make_case(7, sensors=1, steps=10, quantum=quantum, var_quantum=quantum / 4)
    *history, last = case.cs.abstractions
    dec = IncrementalDecoder(case.cs.n_cells)
    for ab in history:
        dec.add(ab)
    before = dec.decode().xhat.copy()
    others = make_case(8, sensors=1, steps=3, quantum=quantum, var_quantum=quantum / 4)
    for cand in [last, *others.cs.abstractions]:
        got = dec.decode_with(cand)
        full = constraint_set(case.cs.n_cells, *history, cand)
        np.testing.assert_allclose(got.xhat, decode(full).xhat, atol=1e-7)
    np.testing.assert_array_equal(dec.decode().xhat, before)  # not mutated
    dec.add(last)
    again = dec.decode()
    assert again.n_cached >= 1  # the components decode_with solved are reused
    np.testing.assert_allclose(again.xhat, decode(case.cs).xhat, atol=1e-7)


def test_decode_with_uses_the_deductions_of_the_set() -> None:
    """With observations and many deductions only the touched components are re-solved;
    the answer still equals a fresh decode, and a contradicting candidate is reported."""
    case = make_case(9, sensors=2, steps=8, observe=3)
    *history, last = case.cs.abstractions
    dec = IncrementalDecoder(case.cs.n_cells)
    for ab in history:
        dec.add(ab)
    seen = np.flatnonzero(~np.isnan(case.cs.exact))
    dec.observe_exact(seen, case.cs.exact[seen])
    got = dec.decode_with(last)
    assert got.status in OK
    np.testing.assert_allclose(got.xhat, decode(case.cs).xhat, atol=1e-7)
    bad = Abstraction(theta=0, cells=last.cells, group=last.group, mean=1.0 - last.mean,
                      variance=last.variance)
    assert dec.decode_with(bad).status is DecodeStatus.INFEASIBLE


def test_incremental_observations_invalidate_the_result() -> None:
    dec = IncrementalDecoder(4)
    dec.add(group([0, 1, 2, 3], 0.4, 0.05))
    np.testing.assert_allclose(dec.decode().xhat, 0.4, atol=1e-12)
    dec.observe_exact(np.array([0]), np.array([0.1]))
    np.testing.assert_allclose(dec.decode().xhat, [0.1, 0.5, 0.5, 0.5], atol=1e-9)


# -- the Clarabel adapter -----------------------------------------------------------


def test_solver_status_map_and_errors() -> None:
    assert map_status("Solved") is SolverStatus.OPTIMAL
    assert map_status("SolverStatus.AlmostSolved") is SolverStatus.ALMOST_OPTIMAL
    assert map_status("PrimalInfeasible") is SolverStatus.INFEASIBLE
    assert map_status("MaxIterations") is SolverStatus.MAX_ITER
    with pytest.raises(SolverError):
        map_status("Bogus")
    P, q = sp.eye(1, format="csc"), np.array([-1.0])
    A, b = sp.csc_matrix([[1.0]]), np.array([0.25])
    sol = solve_conic(P, q, A, b, n_zero=0, n_nonneg=1)  # min x^2/2 - x, x <= 1/4
    assert sol.status is SolverStatus.OPTIMAL and abs(sol.x[0] - 0.25) < 1e-7
    with pytest.raises(SolverError, match="unknown Clarabel setting"):
        solve_conic(P, q, A, b, n_zero=0, n_nonneg=1, settings={"tolerance": 1})
    with pytest.raises(SolverError, match="inconsistent"):
        solve_conic(P, q, A, b, n_zero=1, n_nonneg=1)


# -- the projection problem and its certificate -------------------------------------


def three_cell_projection() -> BallProjection:
    """The hand-worked case above as a BallProjection (mean-form rows, one exact cone)."""
    return BallProjection(
        c=np.full(3, 0.5), lo=np.zeros(3), hi=np.ones(3),
        G=sp.csr_matrix([[0.5, 0.5, 0.0], [0.0, 0.5, 0.5]]), l=np.array([0.5, 0.7]),
        u=np.array([0.5, 0.7]), cone=np.array([0, 0]), var=np.array([0, 1]),
        val=np.zeros(2), centre=np.array([0.5]), radius=np.array([np.sqrt(0.02)]))


def test_kkt_certificate_hand_worked() -> None:
    """At x = (.4, .6, .8): c-row y_2 = -0.6, then mu = 0.5 and y_1 = 0.3 from the a and b
    rows of x - 1/2 + G^T y + mu D^T v = 0, with v = (-0.1, 0.1)."""
    p = three_cell_projection()
    x = np.array([0.4, 0.6, 0.8])
    good = Multipliers(np.array([0.3, -0.6]), np.zeros(3), np.array([-0.05, 0.05]))
    assert max(float(r.max()) for r in kkt_residuals(p, x, good)) < 1e-15
    wrong_sign = Multipliers(good.y, good.yb, -good.lam)  # mu < 0: not a KKT point
    assert max(float(r.max()) for r in kkt_residuals(p, x, wrong_sign)) > 0.05
    y = np.array([0.3, -0.6])
    other = np.array([0.45, 0.55, 0.85])  # feasible, not optimal: no multipliers fit
    assert max(float(r.max()) for r in kkt_residuals(p, other, Multipliers(
        y, np.zeros(3), np.array([-0.05, 0.05])))) > 0.01


def test_projection_solvers_agree_on_the_hand_worked_case() -> None:
    p = three_cell_projection()
    x_aff, _ = project_affine(p.G, p.u, p.c)
    np.testing.assert_allclose(x_aff, [11 / 30, 19 / 30, 23 / 30], atol=1e-12)
    guess = ActiveSet.violated(p, x_aff)
    assert guess.cones.all()
    res = active_set_newton(p, x_aff, guess)
    np.testing.assert_allclose(res.x, [0.4, 0.6, 0.8], atol=1e-12)
    assert max(float(r.max()) for r in kkt_residuals(p, res.x, res.multipliers)) < 1e-12
    sol, mult = solve_ball_projection(p)
    np.testing.assert_allclose(sol.x, [0.4, 0.6, 0.8], atol=1e-7)
    np.testing.assert_allclose(mult.y, [0.3, -0.6], atol=1e-6)

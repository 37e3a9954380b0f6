"""``common.decoding.solver_clock``: what it counts is what Clarabel reported, call by call."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from common.decoding import solver_clock
from common.decoding.solver import solve_conic


def _qp(center: float):
    """min 1/2 x^2 - center x  s.t.  0 <= x <= 1 (solution clip(center, 0, 1))."""
    P = sp.csc_matrix(np.array([[1.0]]))
    A = sp.csc_matrix(np.array([[1.0], [-1.0]]))
    return P, np.array([-center]), A, np.array([1.0, 0.0])


def test_clock_sums_the_solutions_iterations_and_solve_times_and_nests():
    sols = []
    with solver_clock() as outer:
        P, q, A, b = _qp(0.3)
        sols.append(solve_conic(P, q, A, b, n_zero=0, n_nonneg=2))
        with solver_clock() as inner:
            P, q, A, b = _qp(2.0)
            sols.append(solve_conic(P, q, A, b, n_zero=0, n_nonneg=2))
    np.testing.assert_allclose(sols[0].x, [0.3], atol=1e-7)
    np.testing.assert_allclose(sols[1].x, [1.0], atol=1e-7)
    assert (outer.calls, inner.calls) == (2, 1)
    assert outer.iterations == sols[0].iterations + sols[1].iterations
    assert inner.iterations == sols[1].iterations
    assert outer.solve_s == sols[0].solve_time + sols[1].solve_time
    assert inner.solve_s == sols[1].solve_time
    # the wall time of Clarabel's calls holds its own solve time
    assert outer.clarabel_s >= outer.solve_s > 0.0
    assert outer.clarabel_s >= inner.clarabel_s > 0.0


def test_no_clock_outside_the_block():
    with solver_clock() as clock:
        pass
    P, q, A, b = _qp(0.5)
    solve_conic(P, q, A, b, n_zero=0, n_nonneg=2)
    assert (clock.calls, clock.iterations, clock.clarabel_s) == (0, 0, 0.0)


def test_a_recording_clock_keeps_each_problem_and_solving_it_again_gives_the_same_answer():
    with solver_clock(record=True) as rec, solver_clock() as plain:
        first = solve_conic(*_qp(0.3), n_zero=0, n_nonneg=2)
        second = solve_conic(*_qp(-1.0), n_zero=0, n_nonneg=2)
    assert plain.problems is None and rec.problems is not None and len(rec.problems) == 2
    for problem, sol in zip(rec.problems, (first, second), strict=True):
        again = problem.solve()
        np.testing.assert_array_equal(again.x, sol.x)  # same problem, same solver: same bits
        assert again.iterations == sol.iterations
    np.testing.assert_allclose(second.x, [0.0], atol=1e-7)

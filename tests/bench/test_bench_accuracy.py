"""``tde bench accuracy``: the polished optimum measures an answer's error."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from bench.accuracy import polish_errors
from common.decoding import BallProjection


def two_cells() -> BallProjection:
    """min 1/2 ||x - 1/2||^2 with mean(x) in [0.7, 0.9], x in [0, 1]: x* = (0.7, 0.7)."""
    return BallProjection(
        c=np.full(2, 0.5), lo=np.zeros(2), hi=np.ones(2),
        G=sp.csr_matrix([[0.5, 0.5]]), l=np.array([0.7]), u=np.array([0.9]),
        cone=np.zeros(0, dtype=int), var=np.zeros(0, dtype=int), val=np.zeros(0),
        centre=np.zeros(0), radius=np.zeros(0))


def test_error_of_an_answer_off_the_hand_worked_optimum():
    off = np.array([0.7 + 3e-6, 0.7 - 3e-6])  # feasible, mean exactly 0.7, 3e-6 from x*
    out = polish_errors([(two_cells(), off, 0.0), (two_cells(), np.full(2, 0.7), 0.0)],
                        np.random.default_rng(0), sample=2)
    assert out["certified"] == 2
    assert abs(out["error_max"] - 3e-6) < 1e-12
    assert abs(out["error_median"] - 1.5e-6) < 1e-12  # the median of 3e-6 and 0

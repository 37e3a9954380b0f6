"""The decoder's table and its exact simplifications (common.decoding.deduce)."""

from __future__ import annotations

import numpy as np
import pytest

from common.constraints import Abstraction, ConstraintSet
from common.decoding import DecodeStatus, IncrementalDecoder, decode
from common.decoding.deduce import drop_duplicates, table
from tests.reference_decoder import make_case, max_violation, objective, reference_decode

OK = (DecodeStatus.OPTIMAL, DecodeStatus.ALMOST_OPTIMAL)


def two_groups(cells_a, cells_b, means, variances, *, mean_tol=1e-3, var_tol=1e-4) -> Abstraction:
    cells = np.r_[cells_a, cells_b]
    group = np.r_[np.zeros(len(cells_a), int), np.ones(len(cells_b), int)]
    return Abstraction(theta=0, cells=cells, group=group, mean=means, variance=variances,
                       mean_tol=mean_tol, var_tol=var_tol)


def test_only_exact_duplicates_are_emptied() -> None:
    """Rows 0 and 2 have the same members (in another order) and the same values: row 2 is
    emptied. Row 4 has row 0's members but another variance, rows 1, 3 and 5 other member
    sets: they stay. Row numbers do not change."""
    a = two_groups([0, 1, 2], [3, 4], [0.4, 0.6], [0.01, 0.02])
    b = two_groups([2, 0, 1], [5, 6], [0.4, 0.6], [0.01, 0.02])
    c = two_groups([0, 1, 2], [7, 8], [0.4, 0.5], [0.03, 0.0])
    tab = table([a, b, c])
    out = drop_duplicates(tab)
    assert out.n_groups == tab.n_groups == 6
    counts = np.bincount(out.gid, minlength=6)
    np.testing.assert_array_equal(counts, [3, 2, 0, 2, 3, 2])
    np.testing.assert_array_equal(out.mean, tab.mean)
    assert drop_duplicates(table([a, c])).cells.size == table([a, c]).cells.size


@pytest.mark.parametrize("seed", range(4))
def test_duplicates_match_a_slow_pairwise_reference(seed: int) -> None:
    """Many abstractions drawn from a few member sets (shuffled) and a few values, so that
    copies, permuted copies and near-copies abound: the rows emptied are exactly those
    whose (member set, o, V, tolerances) an earlier row already had."""
    rng = np.random.default_rng(seed)
    cells = rng.permutation(30)
    sets = [cells[4 * i: 4 * i + int(rng.integers(1, 5))] for i in range(6)]  # disjoint
    abstractions = []
    for _ in range(40):
        a, b = rng.choice(len(sets), size=2, replace=False)
        means = rng.choice([0.2, 0.4], size=2)
        variances = rng.choice([0.0, 0.01], size=2)
        abstractions.append(two_groups(rng.permutation(sets[a]), rng.permutation(sets[b]),
                                       means, variances))
    tab = table(abstractions)
    out = drop_duplicates(tab)
    seen, expect = set(), []
    for g in range(tab.n_groups):
        key = (tuple(sorted(tab.cells[tab.gid == g].tolist())), tab.mean[g], tab.var[g],
               tab.mean_tol[g], tab.var_tol[g])
        expect.append(key in seen)
        seen.add(key)
    emptied = np.bincount(out.gid, minlength=tab.n_groups) == 0
    np.testing.assert_array_equal(emptied, expect)
    assert 0 < sum(expect) < tab.n_groups


def test_duplicates_need_equal_tolerances_and_exact_rows_stay() -> None:
    a = two_groups([0, 1], [2, 3], [0.4, 0.6], [0.01, 0.02])
    same = two_groups([0, 1], [2, 3], [0.4, 0.6], [0.01, 0.02])
    looser = two_groups([0, 1], [2, 3], [0.4, 0.6], [0.01, 0.02], mean_tol=2e-3)
    exact = two_groups([0, 1], [2, 3], [0.4, 0.6], [0.01, 0.02], mean_tol=0.0, var_tol=0.0)
    assert drop_duplicates(table([a, same])).cells.size == 4
    assert drop_duplicates(table([a, looser])).cells.size == 8
    assert drop_duplicates(table([exact, exact])).cells.size == 8


@pytest.mark.parametrize("quantum", [0.0, 1 / 4095])
def test_a_repeated_abstraction_changes_nothing(quantum: float) -> None:
    """A Sensor that stays put and sends the same template again: the decode equals the
    decode without the copy (same feasible set), and agrees with the slow reference (in
    exact mode the copy is kept in the QP, which must not matter either)."""
    case = make_case(11, sensors=2, steps=6, observe=1, quantum=quantum,
                     var_quantum=quantum / 4)
    doubled = case.cs.copy()
    for ab in case.cs.abstractions[::2]:
        doubled.add(ab)
    once, twice = decode(case.cs), decode(doubled)
    assert once.status in OK and twice.status in OK
    np.testing.assert_allclose(twice.xhat, once.xhat, atol=1e-7)
    x_ref, _ = reference_decode(doubled)
    assert max_violation(doubled, twice.xhat) < 1e-8
    assert objective(twice.xhat) <= objective(x_ref) + 1e-7
    np.testing.assert_allclose(twice.xhat, x_ref, atol=1e-5)


def test_decode_with_a_repeated_candidate() -> None:
    """decode_with of a candidate equal to an abstraction already in the set: equals the
    plain decode, as decode of the extended set does."""
    case = make_case(12, sensors=1, steps=8, quantum=1 / 4095, var_quantum=0.25 / 4095)
    dec = IncrementalDecoder(case.cs.n_cells)
    for ab in case.cs.abstractions:
        dec.add(ab)
    base = dec.decode()
    again = dec.decode_with(case.cs.abstractions[-1])
    full = ConstraintSet(case.cs.n_cells)
    for ab in [*case.cs.abstractions, case.cs.abstractions[-1]]:
        full.add(ab)
    np.testing.assert_allclose(again.xhat, decode(full).xhat, atol=1e-7)
    np.testing.assert_allclose(again.xhat, base.xhat, atol=1e-7)

"""Method table, Sensor starts and the predefined square routes."""

from __future__ import annotations

import numpy as np
import pytest

from common.grid import window_fits
from common.methods import METHOD_NAMES, SQUARE_SIDE, draw_sensor_starts, method, square_route


def test_method_table_matches_the_paper() -> None:
    assert method("tde").selection == "mdp" and method("tde").transmit_variance
    assert method("greedy").selection == "greedy"
    single = method("tde-single")
    assert (single.selection, single.sensor_policy, single.transmit_variance) == (
        None, "own", False)
    assert method("fi").thetas == (1,) and not method("fi").transmit_variance
    assert method("as").thetas is None and method("as", direction="ccw").direction == "ccw"
    assert set(METHOD_NAMES) >= {"uninformed", "tde", "greedy", "tde-single", "as", "fi"}
    with pytest.raises(ValueError, match="unknown method"):
        method("magic")


def test_square_route_by_hand() -> None:
    r = square_route((10, 10), 60, (64, 64), 7, "cw")
    assert len(r) == 61 and r[0] == (10, 10)
    # clockwise: right along the top, down, left, up: corners after 15, 30, 45, 60 steps
    assert r[SQUARE_SIDE] == (10, 25) and r[30] == (25, 25) and r[45] == (25, 10)
    assert r[60] == (10, 10)
    ccw = square_route((10, 10), 60, (64, 64), 7, "ccw")
    assert ccw[15] == (25, 10) and ccw[30] == (25, 25) and ccw[45] == (10, 25)
    for route in (r, ccw):
        steps = np.abs(np.diff(np.asarray(route), axis=0)).sum(axis=1)
        assert set(steps.tolist()) == {1}


def test_square_route_shifts_inside_and_flies_there_first() -> None:
    r = square_route((60, 60), 60, (64, 64), 7, "cw")
    assert r[0] == (60, 60)
    assert all(window_fits(c, (7, 7), (64, 64)) for c in r)
    steps = np.abs(np.diff(np.asarray(r), axis=0)).sum(axis=1)
    assert set(steps.tolist()) == {1}
    assert (45, 45) in r  # the shifted corner: 64 - 1 - 3 - 15
    with pytest.raises(ValueError, match="direction"):
        square_route((10, 10), 5, (64, 64), 7, "up")


def test_sensor_starts_are_distinct_valid_near_and_seeded() -> None:
    a = draw_sensor_starts(np.random.default_rng(1), 3, (64, 64), 7, (6, 29))
    b = draw_sensor_starts(np.random.default_rng(1), 3, (64, 64), 7, (6, 29))
    assert a == b and len(set(a)) == 3
    for c in a:
        assert window_fits(c, (7, 7), (64, 64))
        assert max(abs(c[0] - 6), abs(c[1] - 29)) <= 16

"""Templates and codebooks: the default codebook, A^theta, pictures, TOML loading and its errors."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

import common.codebook as codebook_module
from common.codebook import (
    SYMBOLS,
    Codebook,
    CodebookError,
    Template,
    default_codebook,
    template_from_grid,
)
from common.codebook_toml import codebook_to_toml, load_codebook
from common.errors import TdeError

EXPECTED_K = {1: 49, 2: 25, 3: 17, 4: 13, 5: 9, 6: 5, 7: 4, 8: 7, 9: 7, 10: 1}


# -- the default codebook ----------------------------------------------------------


def test_default_codebook_shape_and_sizes():
    cb = default_codebook()
    assert len(cb) == 10
    assert cb.thetas == range(1, 11)
    assert cb.window == (7, 7)
    assert {theta: cb.template(theta).k for theta in cb.thetas} == EXPECTED_K
    assert len(cb) <= 2**4  # addressable with the paper's n_a = 4


def test_theta_1_is_full_resolution():
    t = default_codebook().template(1)
    assert t.groups == tuple((q,) for q in range(49))
    np.testing.assert_array_equal(t.matrix().toarray(), np.eye(49))


def test_theta_8_rows_and_theta_9_columns():
    cb = default_codebook()
    rows, cols = cb.template(8), cb.template(9)
    assert rows.groups == tuple(tuple(range(7 * r, 7 * r + 7)) for r in range(7))
    assert cols.groups == tuple(tuple(range(c, 49, 7)) for c in range(7))


def test_theta_10_whole_window_mean_and_2_grey_border():
    cb = default_codebook()
    assert cb.template(10).groups == (tuple(range(49)),)
    centre5 = cb.template(2)
    covered = {q for g in centre5.groups for q in g}
    border = {r * 7 + c for r in range(7) for c in range(7) if r in (0, 6) or c in (0, 6)}
    assert covered.isdisjoint(border) and len(covered) == 25
    assert all(len(g) == 1 for g in centre5.groups)


def test_rings_are_chebyshev_rings_outermost_first():
    rings = default_codebook().template(7)
    for i, g in enumerate(rings.groups):
        dist = {max(abs(q // 7 - 3), abs(q % 7 - 3)) for q in g}
        assert dist == {3 - i}
    assert [len(g) for g in rings.groups] == [24, 16, 8, 1]


def test_default_groups_are_disjoint_and_inside_window():
    for t in default_codebook().templates:
        members = [q for g in t.groups for q in g]
        assert len(members) == len(set(members))
        assert all(0 <= q < 49 for q in members)
        assert t.k <= 49


def _slow_matrix(t: Template) -> np.ndarray:
    A = np.zeros((t.k, t.height * t.width))
    for i, g in enumerate(t.groups):
        for q in g:
            A[i, q] = 1.0 / len(g)
    return A


@pytest.mark.parametrize("theta", range(1, 11))
def test_matrix_matches_definition(theta):
    t = default_codebook().template(theta)
    A = t.matrix()
    assert A.shape == (t.k, 49)
    assert A.format == "csr"
    np.testing.assert_allclose(A.toarray(), _slow_matrix(t), rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.asarray(A.sum(axis=1)).ravel(), 1.0)


def _docstring_pictures() -> dict[int, tuple[str, int, str]]:
    """Parse the default codebook's pictures out of the module docstring."""
    lines = codebook_module.__doc__.splitlines()
    out: dict[int, tuple[str, int, str]] = {}
    for n, line in enumerate(lines):
        for m in re.finditer(r"theta=(\d+) (\S+) k=(\d+)", line):
            rows = [lines[n + 1 + r][m.start() : m.start() + 7] for r in range(7)]
            out[int(m.group(1))] = (m.group(2), int(m.group(3)), "\n".join(rows))
    return out


def test_docstring_pictures_match_the_default_codebook():
    cb = default_codebook()
    documented = _docstring_pictures()
    assert sorted(documented) == list(cb.thetas)
    for theta, (name, k, picture) in documented.items():
        t = cb.template(theta)
        assert (t.name, t.k, t.picture()) == (name, k, picture)


def test_picture_hand_example_and_left_out_cells():
    t = Template("t", 3, 3, ((4,), (0, 1, 2)))
    assert t.picture() == "BBB\n.A.\n..."
    assert t.picture().count(".") == 5


def test_picture_with_more_groups_than_symbols_uses_numbers():
    n = 11
    t = Template("big", n, n, tuple((q,) for q in range(n * n - 1)))
    assert t.k > len(SYMBOLS)
    rows = t.picture().splitlines()
    assert rows[0].split()[:3] == ["0", "1", "2"]
    assert rows[-1].split()[-1] == "..."
    assert rows[-1].split()[-2] == "119"


def test_groups_sorted_and_labels():
    t = Template("t", 3, 3, [[2, 0], [8]])
    assert t.groups == ((0, 2), (8,))
    np.testing.assert_array_equal(t.labels(), [[0, -1, 0], [-1, -1, -1], [-1, -1, 1]])
    np.testing.assert_array_equal(t.members, [0, 2, 8])
    np.testing.assert_array_equal(t.member_group, [0, 0, 1])
    np.testing.assert_array_equal(t.sizes, [2, 1])


def test_template_lookup_is_one_based():
    cb = default_codebook()
    assert cb.template(1).name == "full"
    assert cb.template(10).name == "mean"
    assert cb.theta_of("rows") == 8
    for bad in (0, 11, -1, 1.0, True):
        with pytest.raises(CodebookError):
            cb.template(bad)
    with pytest.raises(CodebookError, match="no template named"):
        cb.theta_of("nope")


# -- template validation -----------------------------------------------------------


@pytest.mark.parametrize(
    ("groups", "height", "width", "fault"),
    [
        (((0, 1), ()), 3, 3, "group 1 is empty"),
        (((0, 1), (1, 2)), 3, 3, r"cell \(0, 1\) is in group 0 and group 1"),
        (((0, 0),), 3, 3, "listed twice"),
        (((9,),), 3, 3, "outside the 3x3 window"),
        (((-1,),), 3, 3, "outside the 3x3 window"),
        ((), 3, 3, "k = 0"),
        (((0,),), 4, 3, "height must be an odd integer"),
        (((0,),), 3, 0, "width must be an odd integer"),
        (((0,),), 3, 2**63 - 1, r"width must be an odd integer in 1\.\.63"),
        (((0.5,),), 3, 3, "non-integer"),
    ],
)
def test_template_rejects_bad_groups(groups, height, width, fault):
    with pytest.raises(CodebookError, match=fault) as info:
        Template("bad", height, width, groups)
    assert "'bad'" in str(info.value)
    assert isinstance(info.value, TdeError) and isinstance(info.value, ValueError)


def test_codebook_rejects_empty_mixed_and_duplicate():
    a = Template("a", 3, 3, ((0,),))
    with pytest.raises(CodebookError, match="no templates"):
        Codebook(())
    with pytest.raises(CodebookError, match="mixed window sizes"):
        Codebook((a, Template("b", 5, 5, ((0,),))))
    with pytest.raises(CodebookError, match="duplicate template names"):
        Codebook((a, Template("a", 3, 3, ((1,),))))


def test_grid_first_appearance_order_and_spaces():
    t = template_from_grid("g", "\n  z z y\n x . y\n x x x\n")
    assert t.groups == ((0, 1), (2, 5), (3, 6, 7, 8))
    assert t.picture() == "AAB\nC.B\nCCC"


# -- TOML ---------------------------------------------------------------------------


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "codebook.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_load_both_forms(tmp_path):
    path = _write(
        tmp_path,
        '''
window = [3, 3]

[[template]]
name = "corners"
grid = """
A.B
...
C.D
"""

[[template]]
name = "cells"
height = 3
width = 3
groups = [[[0, 0], [0, 1]], [[2, 2]]]

[[template]]
name = "cells-default-window"
groups = [[[1, 1]]]
''',
    )
    cb = load_codebook(path)
    assert len(cb) == 3 and cb.window == (3, 3) and cb.source == str(path)
    assert cb.template(1).groups == ((0,), (2,), (6,), (8,))
    assert cb.template(2).groups == ((0, 1), (8,))
    assert cb.template(3).groups == ((4,),)


def test_toml_round_trip_of_default_and_big_codebooks(tmp_path):
    cb = default_codebook()
    assert load_codebook(_write(tmp_path, codebook_to_toml(cb))) == cb
    big = Codebook((Template('odd "name"', 11, 11, tuple((q,) for q in range(121))),))
    assert load_codebook(_write(tmp_path, codebook_to_toml(big))) == big


_X3 = '[[template]]\nname = "x"\nheight = 3\nwidth = 3\n'
_GOOD = '[[template]]\nname = "a"\ngrid = """\nAAA\nB.B\nCCC\n"""\n'


@pytest.mark.parametrize(
    ("text", "fault"),
    [
        ("", "no templates"),
        ("window = [3, 3]\n", "no templates"),
        (
            _X3 + "groups = [[[0, 0]], [[3, 0]]]\n",
            r"template 'x'.*\(3, 0\) outside the 3x3 window",
        ),
        (
            _X3 + "groups = [[[0, 0]], [[1, 1], [0, 0]]]\n",
            r"template 'x'.*cell \(0, 0\) is in group 0 and group 1",
        ),
        (
            _X3 + "groups = [[[0, 0]], []]\n",
            r"template 'x'.*group 1 is empty",
        ),
        (
            '[[template]]\nname = "x"\ngrid = """\nAAA\nBB\nCCC\n"""\n',
            r"template 'x'.*different lengths",
        ),
        (
            '[[template]]\nname = "x"\nheight = 5\nwidth = 5\ngrid = """\nAAA\nBBB\nCCC\n"""\n',
            r"template 'x'.*wrong grid size",
        ),
        (
            _GOOD
            + '[[template]]\nname = "y"\ngrid = """\nAAAAA\nAAAAA\nAAAAA\nAAAAA\nAAAAA\n"""\n',
            r"#2 \(theta=2\): template 'y'.*mixed window sizes",
        ),
        ("window = [5, 5]\n" + _GOOD, r"template 'a'.*mixed window sizes"),
        (_GOOD + _GOOD, "duplicate template names"),
        ('[[template]]\nname = "x"\ngrid = "A"\ngroups = [[[0, 0]]]\n', "exactly one of"),
        ('[[template]]\nname = "x"\ngroups = [[[0, 0]]]\n', "needs 'height' and 'width'"),
        ('[[template]]\nname = "x"\nheight = 3\ngroups = [[[0, 0]]]\n', "both 'height'"),
        ('[[template]]\ngrid = "A"\n', "non-empty string 'name'"),
        ('[[template]]\nname = "x"\ngird = "A"\n', "unknown keys"),
        ("templates = 3\n", "unknown top-level keys"),
        ("window = [3]\n" + _GOOD, "'window' must be"),
        ("template = 3\n", "array of tables"),
        (
            _X3 + 'groups = [[[0, "a"]]]\n',
            "expected \\[row, col\\]",
        ),
        ('[[template]]\nname = "x"\ngrid = """\n...\n"""\n', "k = 0"),
        ('[[template]]\nname = "x"\ngrid = """\nAA\nAA\n"""\n', "odd integer"),
        ("this is = = not toml", "not|cannot read"),
    ],
)
def test_load_errors_name_file_template_and_fault(tmp_path, text, fault):
    path = _write(tmp_path, text)
    with pytest.raises(CodebookError, match=fault) as info:
        load_codebook(path)
    assert str(path) in str(info.value)


def test_load_missing_file(tmp_path):
    with pytest.raises(CodebookError, match="no such file"):
        load_codebook(tmp_path / "absent.toml")

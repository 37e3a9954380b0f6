"""Tests of the common.maps loaders: Moving AI .map, .npy, and what every loader refuses.

Reference results come from hand-worked examples of the format definitions. The ROS
map_server loader has its own file, test_maps_ros.py.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from common.grid import MapError
from common.maps import load_map, load_movingai_map, load_npy_map
from tests.common.maps_helpers import FUZZ, assert_map_error


# -- Moving AI -------------------------------------------------------------------
def test_movingai_hand_worked(tmp_path: Path) -> None:
    path = tmp_path / "m.map"
    path.write_bytes(b"type octile\r\nheight 2\r\nwidth 4\r\nmap\r\n.GS@\r\nOTW.\r\n\r\n")
    g = load_movingai_map(path)
    np.testing.assert_array_equal(g.values, [[0, 0, 0, 1], [1, 1, 1, 0]])
    assert g.source == str(path)


@pytest.mark.parametrize(("text", "match"), [
    ("type octile\nheight 2\nwidth 2\n", "header needs 4 lines"),
    ("height 2\nwidth 2\nmap\n..\n..\n", "line 1: expected 'type <value>'"),
    ("type grid\nheight 1\nwidth 2\nmap\n..\n", "line 1: expected 'type octile'"),
    ("type octile\nheight two\nwidth 2\nmap\n..\n", "line 2: height must be a positive integer"),
    ("type octile\nheight 1\nwidth 0\nmap\n\n", "line 3: width must be a positive integer"),
    ("type octile\nheight " + "9" * 5000 + "\nwidth 2\nmap\n..\n", "at most 9 digits"),
    ("type octile\nwidth 2\nheight 1\nmap\n..\n", "line 2: expected 'height <value>'"),
    ("type octile\nheight 1\nwidth 2\nmaps\n..\n", "line 4: expected 'map'"),
    ("type octile\nheight 3\nwidth 2\nmap\n..\n..\n", "2 map rows, header says height 3"),
    ("type octile\nheight 1\nwidth 2\nmap\n..\n..\n", "2 map rows, header says height 1"),
    ("type octile\nheight 2\nwidth 3\nmap\n...\n..\n", "map row 1 (line 6) has 2 characters"),
    ("type octile\nheight 2\nwidth 3\nmap\n...\n.x.\n", "map row 1, col 1 (line 6): unknown "
                                                      "character 'x'"),
])
def test_movingai_errors(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "bad.map"
    path.write_text(text)
    assert_map_error(load_map, path, names=path, match=match)


def test_movingai_not_ascii(tmp_path: Path) -> None:
    path = tmp_path / "bad.map"
    path.write_bytes(b"type octile\nheight 1\nwidth 1\nmap\n\xff\n")
    assert_map_error(load_map, path, names=path, match="not ASCII text (byte 33)")


@FUZZ
@given(st.lists(st.text(".GS@OTW", min_size=3, max_size=3), min_size=1, max_size=4))
def test_movingai_matches_char_count(tmp_path: Path, rows: list[str]) -> None:
    path = tmp_path / "m.map"
    path.write_text(f"type octile\nheight {len(rows)}\nwidth 3\nmap\n" + "\n".join(rows))
    g = load_map(path)
    want = [[1.0 if ch in "@OTW" else 0.0 for ch in row] for row in rows]
    np.testing.assert_array_equal(g.values, want)


@FUZZ
@given(st.binary(max_size=60))
def test_movingai_random_bytes_never_crash(tmp_path: Path, data: bytes) -> None:
    path = tmp_path / "f.map"
    path.write_bytes(b"type octile\nheight 2\nwidth 2\nmap\n" + data)
    try:
        g = load_map(path)
    except MapError as e:
        assert str(path) in str(e)
    else:
        assert g.shape == (2, 2)


# -- .npy --------------------------------------------------------------------------
def test_npy_numeric_and_bool(tmp_path: Path) -> None:
    a = np.array([[0.0, 0.25], [1.0, 0.5]])
    np.save(tmp_path / "a.npy", a)
    np.testing.assert_array_equal(load_npy_map(tmp_path / "a.npy").values, a)
    np.save(tmp_path / "b.npy", np.array([[True, False]]))
    np.testing.assert_array_equal(load_map(tmp_path / "b.npy").values, [[1.0, 0.0]])
    np.save(tmp_path / "c.npy", np.asfortranarray(np.array([[0, 1, 1], [1, 0, 0]], np.uint8)))
    np.testing.assert_array_equal(load_map(tmp_path / "c.npy").values, [[0, 1, 1], [1, 0, 0]])


@pytest.mark.parametrize(("array", "match"), [
    (np.array([[0.5, None]], dtype=object), "not a valid .npy array file"),
    (np.zeros((2, 2, 2)), "expected a 2-D array, got shape (2, 2, 2)"),
    (np.zeros(3), "expected a 2-D array"),
    (np.array([[0.5, 1.5]]), "must lie in [0, 1]"),
    (np.array([[0.5, np.nan]]), "must be finite"),
    (np.array([[1j]]), "is not bool or real numbers"),
    (np.array([["a"]]), "is not bool or real numbers"),
    (np.zeros((0, 3)), ""),
])
def test_npy_errors(tmp_path: Path, array: np.ndarray, match: str) -> None:
    path = tmp_path / "x.npy"
    np.save(path, array, allow_pickle=True)
    assert_map_error(load_map, path, names=path, match=match)


def test_npy_garbled_files(tmp_path: Path) -> None:
    path = tmp_path / "x.npy"
    np.save(path, np.zeros((50, 50)))
    path.write_bytes(path.read_bytes()[:300])  # header promises 20000 bytes
    assert_map_error(load_map, path, names=path, match="not a valid .npy")
    path.write_bytes(b"")
    assert_map_error(load_map, path, names=path, match="not a valid .npy")
    np.savez(tmp_path / "z.npz", a=np.zeros((2, 2)))
    (tmp_path / "z.npz").rename(path)
    assert_map_error(load_map, path, names=path, match=".npz archive")
    assert_map_error(load_map, tmp_path / "no.npy", names="no.npy", match="cannot read")



@pytest.mark.parametrize("header", [
    "{'descr': '<f8', 'fortran_order': False, 'shape': (2, -323), }",  # OverflowError
    "{'descr': '<f8', 'fortran_order': False, 'shape': (True, 2), }",  # TypeError
    "{'descr': '<f8', 'fortran_order': False, 'shape': (2, 2), ",      # SyntaxError
    "{1: 2}",                                                            # not the keys
    "{'descr': '<f8', 'fortran_order': False, 'shape': (2, 2)} " + "'" * 3,  # TokenError
])
def test_npy_header_that_numpy_cannot_parse_is_a_map_error(tmp_path: Path, header: str) -> None:
    """numpy parses the .npy header as a Python literal and lets its errors through."""
    path = tmp_path / "h.npy"
    text = header.encode() + b" " * (118 - len(header)) + b"\n"
    path.write_bytes(b"\x93NUMPY\x01\x00" + len(text).to_bytes(2, "little") + text + b"\0" * 32)
    assert_map_error(load_map, path, names=path, match="not a valid .npy")


@FUZZ
@given(st.binary(max_size=80), st.sampled_from([b"", b"\x93NUMPY\x01\x00", b"PK\x03\x04"]))
def test_npy_random_bytes_never_crash(tmp_path: Path, data: bytes, prefix: bytes) -> None:
    path = tmp_path / "f.npy"
    path.write_bytes(prefix + data)
    with pytest.raises(MapError) as info:
        load_map(path)
    assert str(path) in str(info.value)


def test_npy_junk_is_not_blamed_on_pickles(tmp_path: Path) -> None:
    path = tmp_path / "j.npy"
    path.write_bytes(b"\x80\x04junk that is no array")
    assert_map_error(load_map, path, names=path, match="no NumPy header")
    with pytest.raises(MapError) as info:
        load_map(path)
    assert "pickle" not in str(info.value)


@pytest.mark.parametrize("ext", [".map", ".npy", ".yaml"])
def test_devices_and_fifos_are_refused_without_reading(tmp_path: Path, ext: str) -> None:
    import os

    dev = tmp_path / f"zero{ext}"
    dev.symlink_to("/dev/zero")  # endless: a read would exhaust memory
    assert_map_error(load_map, dev, names=dev, match="not a regular file")
    fifo = tmp_path / f"fifo{ext}"
    os.mkfifo(fifo)  # a read would block for ever
    assert_map_error(load_map, fifo, names=fifo, match="not a regular file")


def test_oversized_map_files_are_refused_without_reading(tmp_path: Path, monkeypatch) -> None:
    import common.ros_map

    monkeypatch.setattr(common.ros_map, "MAX_MAP_FILE_BYTES", 100)
    path = tmp_path / "big.map"
    path.write_text("type octile\nheight 1\nwidth 200\nmap\n" + "." * 200 + "\n")
    assert_map_error(load_map, path, names=path, match="more than the")


def test_unknown_extension_and_directory(tmp_path: Path) -> None:
    assert_map_error(load_map, tmp_path / "m.png", names="m.png",
                     match="unknown map file extension '.png'")
    (tmp_path / "d.map").mkdir()
    assert_map_error(load_map, tmp_path / "d.map", names="d.map", match="cannot read")



"""Tests of the common.maps loaders: ROS map_server YAML + PGM, Moving AI .map, .npy.

Reference results come from hand-worked examples of the format definitions and
from a slow, independent formulation (the per-pixel map_server rule).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from maps_helpers import FUZZ, assert_map_error

from common.grid import MapError
from common.maps import (
    load_map,
    load_movingai_map,
    load_npy_map,
    load_ros_map,
    parse_pgm,
)


# -- helpers -------------------------------------------------------------------
def pgm_bytes(pixels: np.ndarray, maxval: int = 255, kind: str = "P5",
              comment: bool = True) -> bytes:
    h, w = pixels.shape
    head = f"{kind}\n" + ("# written by a test\n" if comment else "") + f"{w} {h}\n{maxval}\n"
    if kind == "P2":
        body = "\n".join(" ".join(str(int(v)) for v in row) for row in pixels) + "\n"
        return head.encode() + body.encode()
    dtype = np.uint8 if maxval < 256 else np.dtype(">u2")
    return head.encode() + pixels.astype(dtype).tobytes()


YAML_OK = {"image": "m.pgm", "resolution": "0.05", "origin": "[-10.0, -10.0, 0.0]",
           "negate": "0", "occupied_thresh": "0.65", "free_thresh": "0.196"}


def write_ros(tmp: Path, pixels: np.ndarray | None, *, maxval: int = 255, kind: str = "P5",
              image_bytes: bytes | None = None, **fields: str | None) -> Path:
    """A YAML + PGM pair in tmp; ``field=None`` drops a key, ``field=...`` overrides it."""
    cfg = {**YAML_OK, **fields}
    text = "".join(f"{k}: {v}\n" for k, v in cfg.items() if v is not None)
    (tmp / "map.yaml").write_text(text)
    data = image_bytes if image_bytes is not None else pgm_bytes(pixels, maxval, kind)
    (tmp / (_unq(cfg.get("image") or "") or "m.pgm")).write_bytes(data)
    return tmp / "map.yaml"


def _unq(s: str) -> str:
    return s.strip("'\"")


def ref_ros_cell(pixel: int, maxval: int, negate: bool, occ: float, free: float, mode: str,
                 unknown: float) -> float:
    """map_server's rule for one pixel, written out as its C++ reads."""
    if negate:
        pixel = maxval - pixel
    if mode == "raw":
        return unknown if pixel == 255 else pixel / 100
    p = (maxval - pixel) / maxval
    if p > occ:
        return 1.0
    if p < free:
        return 0.0
    return unknown if mode == "trinary" else (p - free) / (occ - free)


# -- ROS map_server --------------------------------------------------------------
# pixel: 0 black, 254, 205 (turtlebot's unknown grey), 100, 255 white
PIX = np.array([[0, 254, 205], [100, 255, 160]])


def test_ros_trinary_hand_worked(tmp_path: Path) -> None:
    # p = (255 - pixel)/255: 1.0 occ, 0.0039 free, 0.19608 (> 0.196) unknown, 0.608 unknown,
    # 0 free, 0.3725 unknown.
    g = load_ros_map(write_ros(tmp_path, PIX))
    np.testing.assert_array_equal(g.values, [[1.0, 0.0, 0.5], [0.5, 0.0, 0.5]])
    assert load_ros_map(tmp_path / "map.yaml", unknown=0.3).values[0, 2] == 0.3


def test_ros_negate_and_scale_hand_worked(tmp_path: Path) -> None:
    # negate: p = pixel/255: 0 free, 0.996 occ, 0.804 occ, 0.392 unknown, 1 occ, 0.627 unknown
    g = load_ros_map(write_ros(tmp_path, PIX, negate="1"))
    np.testing.assert_array_equal(g.values, [[0.0, 1.0, 1.0], [0.5, 1.0, 0.5]])
    g = load_ros_map(write_ros(tmp_path, PIX, mode="scale"))
    p100, p160 = 155 / 255, 95 / 255
    np.testing.assert_allclose(g.values, [[1.0, 0.0, (50 / 255 - 0.196) / (0.65 - 0.196)],
                                          [(p100 - 0.196) / 0.454, 0.0, (p160 - 0.196) / 0.454]])


def test_ros_thresholds_are_strict(tmp_path: Path) -> None:
    # maxval 4: p = (4 - pixel)/4 = 1, .75, .5, .25, 0 exactly; p == occupied_thresh is not
    # occupied and p == free_thresh is not free (map_server's '>' and '<').
    px = np.array([[0, 1, 2, 3, 4]])
    path = write_ros(tmp_path, px, maxval=4, occupied_thresh="0.75", free_thresh="0.25")
    np.testing.assert_array_equal(load_map(path, unknown=0.5).values, [[1, 0.5, 0.5, 0.5, 0]])
    path = write_ros(tmp_path, px, maxval=4, occupied_thresh="0.75", free_thresh="0.25",
                     mode="scale")
    np.testing.assert_array_equal(load_map(path).values, [[1, 1, 0.5, 0, 0]])


def test_ros_raw_mode(tmp_path: Path) -> None:
    g = load_ros_map(write_ros(tmp_path, np.array([[0, 50, 100, 255]]), mode="raw"), unknown=0.25)
    np.testing.assert_array_equal(g.values, [[0.0, 0.5, 1.0, 0.25]])
    assert_map_error(load_ros_map, write_ros(tmp_path, np.array([[0, 101]]), mode="raw"),
                     names="m.pgm", match="row 0, col 1 is 101")


@FUZZ
@given(hnp.arrays(np.int64, hnp.array_shapes(min_dims=2, max_dims=2, max_side=6),
                  elements=st.integers(0, 255)),
       st.booleans(), st.sampled_from(["trinary", "scale", "raw"]), st.sampled_from(["P5", "P2"]),
       st.sampled_from([255, 1000]))
def test_ros_matches_per_pixel_rule(tmp_path: Path, pixels, negate, mode, kind, maxval) -> None:
    if mode == "raw":
        pixels = np.where(pixels > 100, 255, pixels)  # valid occupancy percentages ...
        pixels = 255 - pixels if negate else pixels  # ... after negation
        maxval = 255
    path = write_ros(tmp_path, pixels, maxval=maxval, kind=kind, mode=mode,
                     negate="1" if negate else "0")
    got = load_map(path, unknown=0.4).values
    want = [[ref_ros_cell(int(v), maxval, negate, 0.65, 0.196, mode, 0.4) for v in row]
            for row in pixels]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def test_pgm_header_comments_16bit_and_ascii() -> None:
    px = np.array([[0, 300, 65535], [7, 8, 9]])
    data = b"P5 # c1\n#c2\n 3\t# c3\n2 # c4\n65535\n" + px.astype(">u2").tobytes()
    pixels, maxval = parse_pgm(data)
    np.testing.assert_array_equal(pixels, px)
    assert maxval == 65535
    pixels, maxval = parse_pgm(b"P2\n# c\n3 2\n# c\n9\n1 2 3 # c\n4\n5 6\n")
    np.testing.assert_array_equal(pixels, [[1, 2, 3], [4, 5, 6]])
    assert maxval == 9


def test_ros_yaml_syntax_and_paths(tmp_path: Path) -> None:
    (tmp_path / "img").mkdir()
    (tmp_path / "img" / "a b.pgm").write_bytes(pgm_bytes(np.array([[0, 255]])))
    (tmp_path / "map.YML").write_text(
        "# a map\n---\nimage: 'img/a b.pgm'  # relative to this file\nresolution: 0.1\n\n"
        "origin: [0, 0, 0]\nnegate: false\noccupied_thresh: 0.65\nfree_thresh: 0.2\n"
        "mode: trinary\n")
    np.testing.assert_array_equal(load_map(tmp_path / "map.YML").values, [[1.0, 0.0]])
    other = tmp_path / "elsewhere"
    other.mkdir()
    (other / "map.yaml").write_text((tmp_path / "map.YML").read_text().replace(
        "'img/a b.pgm'", str(tmp_path / "img" / "a b.pgm")))
    np.testing.assert_array_equal(load_map(other / "map.yaml").values, [[1.0, 0.0]])


@pytest.mark.parametrize(("fields", "match"), [
    ({"negate": None}, "missing key(s) negate"),
    ({"image": None, "origin": None}, "missing key(s) image, origin"),
    ({"mode": "trinary\nmode: scale"}, "duplicate key 'mode'"),
    ({"colour": "red"}, "unknown key 'colour'"),
    ({"resolution": "fast"}, "resolution must be a number"),
    ({"resolution": "-1"}, "resolution must be > 0"),
    ({"resolution": "nan"}, "resolution must be finite"),
    ({"origin": "[1, 2]"}, "origin must be a list [x, y, yaw]"),
    ({"origin": "1, 2, 3"}, "origin must be a list"),
    ({"origin": "[1, x, 3]"}, "origin must be a number"),
    ({"negate": "2"}, "negate must be 0 or 1"),
    ({"occupied_thresh": "1.5"}, "occupied_thresh must lie in [0, 1]"),
    ({"free_thresh": "0.7"}, "free_thresh (0.7) must be below occupied_thresh"),
    ({"mode": "fuzzy"}, "mode must be one of trinary, scale, raw"),
    ({"image": "''"}, "image must name a file"),
    ({"image": "nothere.pgm"}, "is missing or not a file"),
])
def test_ros_yaml_errors(tmp_path: Path, fields: dict, match: str) -> None:
    path = write_ros(tmp_path, PIX, **fields)
    if fields.get("image") == "nothere.pgm":
        (tmp_path / "nothere.pgm").unlink()
    assert_map_error(load_map, path, names=path, match=match)


def test_ros_yaml_bad_lines(tmp_path: Path) -> None:
    path = tmp_path / "map.yaml"
    for text, match in [("image m.pgm\n", "line 1: expected 'key: value'"),
                        ("image:\n", "line 1: expected 'key: value'"),
                        ("a b: 1\n", "line 1: expected 'key: value'")]:
        path.write_text(text)
        assert_map_error(load_map, path, names=path, match=match)
    path.write_bytes(b"image: m\xe9.pgm\n")  # Latin-1, not UTF-8
    assert_map_error(load_map, path, names=path, match="not UTF-8")
    assert_map_error(load_map, tmp_path / "none.yaml", names="none.yaml", match="cannot read")
    assert_map_error(load_map, path, unknown=1.5, names=path, match="unknown-cell value")


@pytest.mark.parametrize(("data", "match"), [
    (b"P6\n1 1\n255\n\x00\x00\x00", "not a PGM image"),
    (b"", "not a PGM image"),
    (b"P5\n2 2\n255\n\x00\x00\x00", "truncated: 3 bytes"),
    (b"P5\n2 1\n255\n\x00\x00\x00", "has trailing bytes"),
    (b"P5\n2 1\n", "maxval is missing"),
    (b"P5\n2 x 255\n\x00\x00", "height is missing"),
    (b"P52 1 255\n\x00\x00", "expected a blank before width"),
    (b"P5\n0 1\n255\n", "need width, height >= 1"),
    (b"P5\n1 1\n70000\n\x00\x00", "1 <= maxval <= 65535"),
    (b"P5\n99999999999 1\n255\n\x00", "at most 9 digits"),
    (b"P5\n2 1\n100\n\x00\xc8", "row 0, col 1 is 200 > maxval 100"),
    (b"P2\n2 2\n255\n1 2 3\n", "has 3 pixel values"),
    (b"P2\n2 1\n255\n1 -2\n", "'-2' is not an integer in 0..65535"),
    (b"P2\n2 1\n255\n1 " + b"9" * 20 + b"\n", "is not an integer in 0..65535"),
])
def test_pgm_errors_name_the_image(tmp_path: Path, data: bytes, match: str) -> None:
    path = write_ros(tmp_path, None, image_bytes=data)
    assert_map_error(load_map, path, names=tmp_path / "m.pgm", match=match)


@FUZZ
@given(st.binary(max_size=64), st.sampled_from([b"", b"P5", b"P2", b"P5\n3 2\n255\n"]))
def test_pgm_random_bytes_never_crash(data: bytes, prefix: bytes) -> None:
    try:
        pixels, maxval = parse_pgm(prefix + data, "fuzz.pgm")
    except MapError as e:
        assert "fuzz.pgm" in str(e)
    else:
        assert pixels.ndim == 2 and pixels.max() <= maxval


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


def test_ros_yaml_image_name_too_long_for_the_file_system(tmp_path: Path) -> None:
    path = tmp_path / "m.yaml"
    path.write_text(f"image: {'a' * 300}.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n"
                    "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n")
    assert_map_error(load_map, path, names=path, match="image file")


@FUZZ
@given(st.binary(max_size=80), st.sampled_from([b"", b"\x93NUMPY\x01\x00", b"PK\x03\x04"]))
def test_npy_random_bytes_never_crash(tmp_path: Path, data: bytes, prefix: bytes) -> None:
    path = tmp_path / "f.npy"
    path.write_bytes(prefix + data)
    with pytest.raises(MapError) as info:
        load_map(path)
    assert str(path) in str(info.value)


def test_ros_yaml_may_have_utf8_comments(tmp_path: Path) -> None:
    path = write_ros(tmp_path, PIX)
    path.write_text("# carte de l'étage, façade nord\n" + path.read_text(), encoding="utf-8")
    (tmp_path / "plain").mkdir()
    plain = write_ros(tmp_path / "plain", PIX)
    np.testing.assert_array_equal(load_map(path).values, load_map(plain).values)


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



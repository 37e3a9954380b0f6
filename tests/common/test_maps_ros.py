"""Tests of the ROS map_server loader (common.ros_map via common.maps): YAML + PGM.

Reference results come from hand-worked examples of the format definition and from a
slow, independent formulation (the per-pixel map_server rule).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from common.grid import MapError
from common.maps import load_map, load_ros_map, parse_pgm
from tests.common.maps_helpers import FUZZ, assert_map_error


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


def test_ros_yaml_image_name_too_long_for_the_file_system(tmp_path: Path) -> None:
    path = tmp_path / "m.yaml"
    path.write_text(f"image: {'a' * 300}.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n"
                    "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n")
    assert_map_error(load_map, path, names=path, match="image file")


def test_ros_yaml_may_have_utf8_comments(tmp_path: Path) -> None:
    path = write_ros(tmp_path, PIX)
    path.write_text("# carte de l'étage, façade nord\n" + path.read_text(), encoding="utf-8")
    (tmp_path / "plain").mkdir()
    plain = write_ros(tmp_path / "plain", PIX)
    np.testing.assert_array_equal(load_map(path).values, load_map(plain).values)

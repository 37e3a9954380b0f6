"""ROS ``map_server`` maps: the flat YAML file and its PGM image (P5 or P2).

Occupancy ``p = (maxval - pixel) / maxval`` (``negate: 0``) or ``pixel / maxval``
(``negate: 1``); ``p > occupied_thresh`` -> 1.0, ``p < free_thresh`` -> 0.0,
otherwise ``unknown`` (trinary, the default mode) or
``(p - free_thresh) / (occupied_thresh - free_thresh)`` (scale). In raw mode the
(negated) pixel is the occupancy in percent. Image row 0 is grid row 0.
Every fault raises :class:`common.grid.MapError` naming the file.
"""

from __future__ import annotations

import math
import re
import stat
from pathlib import Path

import numpy as np

from common.grid import GridMap, MapError

ROS_MODES = ("trinary", "scale", "raw")
_ROS_REQUIRED = ("image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh")
_ROS_KEYS = (*_ROS_REQUIRED, "mode")
_PNM_SPACE = b" \t\n\v\f\r"

#: The largest map file read, in bytes (a 4096 x 4096 float64 .npy is 128 MiB).
MAX_MAP_FILE_BYTES = 256 * 2**20


def check_map_file(path: Path, what: str) -> None:
    """MapError unless ``path`` is a regular file of at most MAX_MAP_FILE_BYTES: a device,
    FIFO or endless file would otherwise hang the reader or exhaust memory."""
    try:
        st = path.stat()
    except OSError as e:
        raise MapError(f"{path}: cannot read {what}: {e.strerror or e}") from None
    if not stat.S_ISREG(st.st_mode):
        kind = "a folder" if stat.S_ISDIR(st.st_mode) else "not a regular file"
        raise MapError(f"{path}: cannot read {what}: {kind}")
    if st.st_size > MAX_MAP_FILE_BYTES:
        raise MapError(f"{path}: {what} is {st.st_size} bytes, more than the "
                       f"{MAX_MAP_FILE_BYTES // 2**20} MiB a map file may have")


def _read_bytes(path: Path, what: str) -> bytes:
    check_map_file(path, what)
    try:
        return path.read_bytes()
    except OSError as e:
        raise MapError(f"{path}: cannot read {what}: {e.strerror or e}") from None


def read_map_text(path: Path, what: str, encoding: str = "ascii") -> str:
    """The text of map file ``path`` (checked by :func:`check_map_file`); MapError naming
    ``what`` if it cannot be read or is not ``encoding`` text."""
    data = _read_bytes(path, what)
    try:
        return data.decode(encoding)
    except UnicodeDecodeError as e:
        raise MapError(f"{path}: {what} is not {encoding.upper()} text (byte {e.start})"
                       ) from None


# -- ROS map_server --------------------------------------------------------------
def load_ros_map(yaml_path: str | Path, *, unknown: float = 0.5) -> GridMap:
    """Load a ROS ``map_server`` map: the YAML file and the PGM image it names.

    The image path is relative to the YAML file's folder (absolute paths are
    kept). See the module docstring for the occupancy semantics; in raw mode pixels
    0..100 give pixel / 100 and 255 gives ``unknown``. ``resolution`` and ``origin`` are
    checked but not kept: a GridMap is in cells, not metres.
    """
    yaml_path = Path(yaml_path)
    if isinstance(unknown, bool) or not isinstance(unknown, int | float) or not 0 <= unknown <= 1:
        raise MapError(f"{yaml_path}: the unknown-cell value must be a number in [0, 1], "
                       f"got {unknown!r}")
    text = read_map_text(yaml_path, "map YAML", "utf-8")
    cfg = _ros_config(_parse_flat_yaml(text, yaml_path), yaml_path)
    image_path = yaml_path.parent / cfg["image"]
    try:
        is_file = image_path.is_file()
    except OSError as e:  # e.g. a name over 255 bytes
        raise MapError(f"{yaml_path}: image file {str(image_path)[:200]!r}: {e.strerror}") from None
    if not is_file:
        raise MapError(f"{yaml_path}: image file {str(image_path)!r} is missing or not a file")
    pixels, maxval = parse_pgm(_read_bytes(image_path, "PGM image"), image_path)
    values = _ros_occupancy(pixels, maxval, cfg, float(unknown), image_path)
    return GridMap(values, source=str(yaml_path))


def _strip_comment(line: str) -> str:
    """Cut a YAML ``#`` comment (at line start or after a blank, outside quotes)."""
    quote = ""
    for i, ch in enumerate(line):
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or line[i - 1].isspace()):
            return line[:i]
    return line


def _parse_flat_yaml(text: str, src: Path) -> dict[str, str]:
    """Strict parser of flat ``key: value`` YAML; values stay strings."""
    out: dict[str, str] = {}
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = _strip_comment(raw).strip()
        if not line or (line == "---" and not out):
            continue
        key, sep, value = line.partition(":")
        key, value = key.strip(), value.strip()
        if not sep or not re.fullmatch(r"[A-Za-z_]+", key) or not value:
            raise MapError(f"{src}: line {lineno}: expected 'key: value', got {raw.strip()!r}")
        if key not in _ROS_KEYS:
            raise MapError(f"{src}: line {lineno}: unknown key {key!r} "
                           f"(known: {', '.join(_ROS_KEYS)})")
        if key in out:
            raise MapError(f"{src}: line {lineno}: duplicate key {key!r}")
        out[key] = value
    missing = [k for k in _ROS_REQUIRED if k not in out]
    if missing:
        raise MapError(f"{src}: missing key(s) {', '.join(missing)}")
    return out


def _unquote(value: str) -> str:
    if len(value) >= 2 and value[0] == value[-1] and value[0] in "'\"":
        return value[1:-1]
    return value


def _yaml_float(raw: str, key: str, src: Path) -> float:
    try:
        value = float(_unquote(raw))
    except ValueError:
        raise MapError(f"{src}: {key} must be a number, got {raw!r}") from None
    if not math.isfinite(value):
        raise MapError(f"{src}: {key} must be finite, got {raw!r}")
    return value


def _ros_config(raw: dict[str, str], src: Path) -> dict:
    """Typed, validated map_server fields."""
    cfg: dict = {"image": _unquote(raw["image"]), "mode": _unquote(raw.get("mode", "trinary"))}
    if not cfg["image"]:
        raise MapError(f"{src}: image must name a file")
    if cfg["mode"] not in ROS_MODES:
        raise MapError(f"{src}: mode must be one of {', '.join(ROS_MODES)}, got {raw['mode']!r}")
    if _yaml_float(raw["resolution"], "resolution", src) <= 0:
        raise MapError(f"{src}: resolution must be > 0 (metres per cell), got {raw['resolution']}")
    origin = raw["origin"]
    if not (origin.startswith("[") and origin.endswith("]")) or len(origin[1:-1].split(",")) != 3:
        raise MapError(f"{src}: origin must be a list [x, y, yaw], got {origin!r}")
    for item in origin[1:-1].split(","):
        _yaml_float(item.strip(), "origin", src)
    negate = _unquote(raw["negate"]).lower()
    if negate not in ("0", "1", "true", "false"):
        raise MapError(f"{src}: negate must be 0 or 1, got {raw['negate']!r}")
    cfg["negate"] = negate in ("1", "true")
    for key in ("occupied_thresh", "free_thresh"):
        cfg[key] = _yaml_float(raw[key], key, src)
        if not 0 <= cfg[key] <= 1:
            raise MapError(f"{src}: {key} must lie in [0, 1], got {raw[key]}")
    if cfg["free_thresh"] >= cfg["occupied_thresh"]:
        raise MapError(f"{src}: free_thresh ({cfg['free_thresh']}) must be below "
                       f"occupied_thresh ({cfg['occupied_thresh']})")
    return cfg


def _ros_occupancy(
    pixels: np.ndarray, maxval: int, cfg: dict, unknown: float, src: Path
) -> np.ndarray:
    """map_server's pixel -> occupancy rule, with occupancy read as traversability."""
    pix = maxval - pixels if cfg["negate"] else pixels
    if cfg["mode"] == "raw":
        bad = (pix > 100) & (pix != 255)
        if bad.any():
            r, c = np.argwhere(bad)[0]
            raise MapError(f"{src}: raw mode needs pixels 0..100 or 255 (unknown), "
                           f"pixel at row {r}, col {c} is {pix[r, c]}")
        return np.where(pix == 255, unknown, pix / 100.0)
    p = pixels / maxval if cfg["negate"] else (maxval - pixels) / maxval
    occ, free = cfg["occupied_thresh"], cfg["free_thresh"]
    between = unknown if cfg["mode"] == "trinary" else (p - free) / (occ - free)
    return np.select([p > occ, p < free], [1.0, 0.0], between)


# -- PGM -----------------------------------------------------------------------
def parse_pgm(data: bytes, src: str | Path = "<bytes>") -> tuple[np.ndarray, int]:
    """Parse a PGM image (P5 binary, 8- or 16-bit big-endian, or P2 ASCII).

    Returns ``(pixels, maxval)``: an int64 ``(height, width)`` array, row 0 at
    the top, and the header's maxval. ``#`` comments in the header are skipped.
    """
    magic = data[:2]
    if magic not in (b"P5", b"P2"):
        raise MapError(f"{src}: not a PGM image (starts with {data[:2]!r}; "
                       "only P5 binary and P2 ASCII PGM are supported)")
    pos, fields = 2, []
    for name in ("width", "height", "maxval"):
        start, pos = _pnm_token(data, pos, name, src)
        fields.append(int(data[start:pos]))
    width, height, maxval = fields
    if width < 1 or height < 1 or not 1 <= maxval <= 65535:
        raise MapError(f"{src}: bad PGM header: width {width}, height {height}, maxval {maxval} "
                       "(need width, height >= 1 and 1 <= maxval <= 65535)")
    if magic == b"P5":
        pixels = _pgm_binary(data[pos + 1:], width, height, maxval, src)
    else:
        pixels = _pgm_ascii(data[pos:], width, height, src)
    if pixels.max() > maxval:
        r, c = np.argwhere(pixels > maxval)[0]
        raise MapError(f"{src}: PGM pixel at row {r}, col {c} is {pixels[r, c]} > maxval {maxval}")
    return pixels, maxval


def _pnm_token(data: bytes, pos: int, name: str, src: str | Path) -> tuple[int, int]:
    """Skip blanks and comments before a header integer; return its byte span."""
    if pos >= len(data) or (data[pos] not in _PNM_SPACE and data[pos] != ord("#")):
        raise MapError(f"{src}: bad PGM header: expected a blank before {name} at byte {pos}")
    while pos < len(data) and (data[pos] in _PNM_SPACE or data[pos] == ord("#")):
        if data[pos] == ord("#"):
            while pos < len(data) and data[pos] not in b"\r\n":
                pos += 1
        else:
            pos += 1
    start = pos
    while pos < len(data) and 48 <= data[pos] <= 57:
        pos += 1
    if not 0 < pos - start <= 9 or pos >= len(data) or data[pos] not in _PNM_SPACE:
        raise MapError(f"{src}: bad PGM header: {name} is missing or not a plain integer "
                       f"of at most 9 digits at byte {start}")
    return start, pos


def _pgm_binary(raster: bytes, width: int, height: int, maxval: int, src) -> np.ndarray:
    depth = 1 if maxval < 256 else 2
    expected = width * height * depth
    if len(raster) != expected:
        what = "truncated" if len(raster) < expected else "has trailing bytes"
        raise MapError(f"{src}: PGM raster {what}: {len(raster)} bytes, header "
                       f"({width}x{height}, maxval {maxval}) needs {expected}")
    dtype = np.uint8 if depth == 1 else np.dtype(">u2")
    return np.frombuffer(raster, dtype=dtype).reshape(height, width).astype(np.int64)


def _pgm_ascii(body: bytes, width: int, height: int, src) -> np.ndarray:
    tokens = re.sub(rb"#[^\r\n]*", b"", body).split()
    if len(tokens) != width * height:
        raise MapError(f"{src}: P2 PGM has {len(tokens)} pixel values, header "
                       f"({width}x{height}) needs {width * height}")
    # (bytes.isdigit is ASCII only; more than 5 digits is above any maxval, 65535)
    bad = next((t for t in tokens if not t.isdigit() or len(t) > 5), None)
    if bad is not None:
        raise MapError(f"{src}: P2 PGM pixel value {bad[:20]!r} is not an integer in 0..65535")
    return np.array([int(t) for t in tokens], dtype=np.int64).reshape(height, width)

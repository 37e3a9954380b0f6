"""Command-line checks: argparse types for counts, seeds, cells, rounds and map sizes (a
bad value is an argparse error, exit 2, one line naming the flag, never a traceback later
in the run) and the output folder, created before any work."""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

from common.errors import UserError
from common.grid import Cell


def _int(text: str, least: int, what: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if value < least:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
    return value


def nonneg_int(text: str) -> int:
    """An integer >= 0 (seeds, indices)."""
    return _int(text, 0, "an integer >= 0")


def pos_int(text: str) -> int:
    """An integer >= 1 (counts: episodes, repeats, workers)."""
    return _int(text, 1, "an integer >= 1")


def pos_float(text: str) -> float:
    """A finite number > 0 (durations in seconds, rates)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return value


def unit_float(text: str) -> float:
    """A number in [0, 1] (a map value)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}") from None
    if not 0.0 <= value <= 1.0:  # also NaN
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}")
    return value


def make_out_dir(path: Path, flag: str = "--out") -> Path:
    """Create the output folder ``path`` now and check it is writable: a bad path then
    fails before the run, instead of losing a finished run's results at the end."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"{flag} {path}: cannot create the folder: {e.strerror or e}") from None
    if not path.is_dir():
        raise UserError(f"{flag} {path}: exists and is not a folder")
    if not os.access(path, os.W_OK | os.X_OK):
        raise UserError(f"{flag} {path}: the folder is not writable")
    return path


def cell(text: str) -> Cell:
    """A cell ``R,C`` (row, col; range-checked against the map later)."""
    parts = text.replace(" ", "").split(",")
    if len(parts) != 2 or not all(p.lstrip("-").isdigit() for p in parts):
        raise argparse.ArgumentTypeError(f"expected R,C (two integers), got {text!r}")
    return int(parts[0]), int(parts[1])


def cells(text: str) -> list[Cell]:
    """Cells ``R,C;R,C`` (Sensor starts)."""
    return [cell(p) for p in text.split(";") if p.strip()]


def rounds(text: str) -> list[int]:
    """Rounds ``T1,T2`` (integers >= 0: the snapshots to draw)."""
    try:
        values = [int(p) for p in text.split(",") if p.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected integers like 8,61, got {text!r}") from None
    if not values or min(values) < 0:
        raise argparse.ArgumentTypeError(f"expected rounds >= 0 like 8,61, got {text!r}")
    return values


def map_size(text: str) -> tuple[int, int]:
    """A map size ``H`` or ``HxW`` (cells, >= 1): ``(H, W)``."""
    parts = text.lower().split("x")
    try:
        dims = [int(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected H or HxW, got {text!r}") from None
    if len(dims) not in (1, 2) or min(dims) < 1:
        raise argparse.ArgumentTypeError(f"expected H or HxW, got {text!r}")
    return (dims[0], dims[-1])

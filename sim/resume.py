"""``tde experiment --resume DIR``: continue an interrupted experiment.

An experiment writes ``config.json`` first and appends each finished episode run to
``runs.partial.csv`` (sim/cli.py, :class:`~sim.cli.PartialRuns`); an interrupted one keeps
both. Resuming checks that the command describes the same experiment as ``config.json``
(everything but the command line itself, ``workers`` and ``cluster``, which change no
result), reads the finished runs back with their types, and runs only the missing ones
(:func:`sim.experiments.run_scenario` with ``done``): the files at the end are byte for
byte those of an uninterrupted run.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

from common.errors import UserError

#: config.json keys a resumed command may change: no result depends on them.
FREE_KEYS = ("command", "workers", "cluster")
_INT = {"sim", "steps", "path_length", "bits"}
_FLOAT = {"cost", "bits_per_sensor"}
_BOOL = {"reached_goal"}


def pairs_of(command: object) -> str:
    """``--pairs`` of a recorded command line (config.json has no key of its own for it)."""
    argv = [str(a) for a in command] if isinstance(command, list) else []
    for k, a in enumerate(argv):
        if a.startswith("--pairs="):
            return a.split("=", 1)[1]
        if a == "--pairs" and k + 1 < len(argv):
            return argv[k + 1]
    return "fixed"


def check_config(folder: Path, config: dict) -> None:
    """Refuse (UserError) unless ``folder/config.json`` is ``config`` but for
    :data:`FREE_KEYS` (``--pairs``, which only the command records, must agree too); the
    message names what differs."""
    path = folder / "config.json"
    try:
        kept = json.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(f"--resume {folder}: no config.json there (not the folder of an "
                        "experiment?)") from None
    except (OSError, ValueError) as e:
        raise UserError(f"--resume {folder}: config.json cannot be read: {e}") from None
    if not isinstance(kept, dict):
        raise UserError(f"--resume {folder}: config.json is not an experiment's")
    mine = json.loads(json.dumps(config))  # tuples as lists, as config.json has them
    differ = [] if pairs_of(kept.get("command")) == pairs_of(mine.get("command")) else ["--pairs"]
    for key in sorted(set(kept) | set(mine)):
        if key in FREE_KEYS or kept.get(key) == mine.get(key):
            continue
        if key == "params" and isinstance(kept.get(key), dict):
            differ += [f"params.{k}" for k in sorted(set(kept[key]) | set(mine[key]))
                       if kept[key].get(k) != mine[key].get(k)]
        else:
            differ.append(key)
    if differ:
        raise UserError(f"--resume {folder}: this command's {', '.join(differ)} differ from "
                        f"{path}'s; give the interrupted experiment's own command")


def finished_runs(folder: Path) -> list[dict]:
    """The episode runs in ``folder/runs.partial.csv`` as the workers returned them (none
    if the file is absent); a row that cannot be read back is refused (UserError)."""
    path = folder / "runs.partial.csv"
    if not path.exists():
        return []
    text = path.read_text()
    if not text.endswith("\n"):  # a write cut short by a kill: that run is not finished
        text = text[: text.rfind("\n") + 1]
    rows = []
    for n, row in enumerate(csv.DictReader(text.splitlines(keepends=True)), start=2):
        try:
            rows.append({k: _typed(k, v) for k, v in row.items()})
        except (TypeError, ValueError):
            raise UserError(f"--resume {folder}: {path.name} line {n} is not a finished "
                            "run; delete that line and resume") from None
    return rows


def _typed(column: str, text: str | None) -> object:
    if text is None:
        raise ValueError(column)
    if column in _INT:
        return int(text)
    if column in _FLOAT:
        return float(text)
    if column in _BOOL:
        if text not in ("True", "False"):
            raise ValueError(text)
        return text == "True"
    return text

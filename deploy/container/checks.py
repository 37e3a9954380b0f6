"""What the container test checks, as pure functions: each returns a list of problems.

An empty list means the check passed. The summaries are the Actor's ``summary.json``
(``tde actor --out``) and ``tde launch --json``: the same keys (actor/runtime_report.py).
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterator
from pathlib import Path

# What must be equal to the reference run of `tde launch` (same mission, same seed).
SAME_AS_REFERENCE = ("reached_goal", "steps", "bits_total", "bits_per_sensor", "sensor_starts",
                     "actor_path")
BAD_VERDICTS = ("malformed", "stale", "duplicate", "forged")
# A PEM private key block: the header and base64 after it (source code that only names
# the header, as common/transport/zenoh/config.py does, is not a key).
PEM_KEY = re.compile(rb"-----BEGIN [A-Z0-9 ]*PRIVATE KEY-----\s*[A-Za-z0-9+/=\s]{40}")
KEY_SCAN_MAX_BYTES = 1 << 20  # PEM keys are small: larger files are not read


def same_as_reference(got: dict, ref: dict) -> list[str]:
    """Problems where a container mission's summary differs from ``tde launch``'s."""
    problems = [f"{key}: {_short(got.get(key))} in the containers, {_short(ref.get(key))} "
                f"with tde launch" for key in SAME_AS_REFERENCE if got.get(key) != ref.get(key)]
    cost, ref_cost = got.get("cost"), ref.get("cost")
    if not (isinstance(cost, float) and isinstance(ref_cost, float)
            and math.isclose(cost, ref_cost, rel_tol=1e-9, abs_tol=1e-9)):
        problems.append(f"cost: {cost} in the containers, {ref_cost} with tde launch")
    return problems


def mission_complete(summary: dict, sensors: int) -> list[str]:
    """Problems unless the goal was reached and every payload of every round was accepted."""
    problems = [] if summary.get("reached_goal") is True else ["the goal was not reached"]
    verdicts = summary.get("verdicts", {})
    runtime = summary.get("runtime", {})
    rounds = runtime.get("rounds_communicated", 0)
    if rounds <= 0:
        problems.append("no round was communicated")
    if verdicts.get("accepted") != rounds * sensors:
        problems.append(f"{verdicts.get('accepted')} payloads accepted, expected {rounds} "
                        f"rounds x {sensors} Sensors")
    problems += [f"{n} payloads {v}" for v in BAD_VERDICTS if (n := verdicts.get(v, 0))]
    if summary.get("rejected"):
        problems.append(f"{summary['rejected']} payloads rejected")
    if runtime.get("missing_at_start"):
        problems.append(f"Sensors missing at the start: {runtime['missing_at_start']}")
    if runtime.get("membership"):
        problems.append(f"membership changed: {runtime['membership']}")
    return problems


def killed_sensor_dropped(summary: dict, killed: int, kept: list[int]) -> list[str]:
    """Problems unless Sensor ``killed`` left mid-mission, the others stayed, and the goal
    was reached (the Actor noticed the dead Sensor and went on without it)."""
    problems = [] if summary.get("reached_goal") is True else ["the goal was not reached"]
    runtime = summary.get("runtime", {})
    rounds = runtime.get("rounds_communicated", 0)
    events = runtime.get("membership", [])
    left = [e["t"] for e in events if e.get("sensor") == killed and e.get("event") == "left"]
    if not left:
        problems.append(f"no 'left' event for the killed Sensor {killed}: {events}")
    elif not 0 < left[0] < rounds:
        problems.append(f"Sensor {killed} left in round {left[0]}, not mid-mission "
                        f"(0 < t < {rounds})")
    others = [e for e in events if e.get("sensor") != killed or e.get("event") != "left"]
    if others:
        problems.append(f"unexpected membership events: {others}")
    links = summary.get("links", {})
    for sid in kept:
        got = links.get(str(sid), {}).get("accepted_messages")
        if got != rounds:
            problems.append(f"Sensor {sid}: {got} payloads accepted, expected {rounds}")
    # Rounds count from 0: a Sensor that left in round t delivered at most rounds 0..t
    # (t + 1 payloads, when it went after its payload of round t was in).
    got = links.get(str(killed), {}).get("accepted_messages")
    if left and got is not None and not 0 < got <= left[0] + 1:
        problems.append(f"Sensor {killed}: {got} payloads accepted before it left in round "
                        f"{left[0]}")
    verdicts = summary.get("verdicts", {})
    problems += [f"{n} payloads {v}" for v in BAD_VERDICTS if (n := verdicts.get(v, 0))]
    return problems


def private_keys_in(root: Path) -> list[str]:
    """Files under ``root`` (an image's file system) that are or hold private keys: any
    ``*.key`` file, and any file under 1 MiB with a PEM private key block in it."""
    found = []
    for path in _files(root):
        rel = "/" + path.relative_to(root).as_posix()
        if path.name.endswith(".key"):
            found.append(rel)
            continue
        try:
            if path.stat().st_size <= KEY_SCAN_MAX_BYTES and PEM_KEY.search(path.read_bytes()):
                found.append(rel)
        except OSError:
            continue
    return found


def _files(root: Path) -> Iterator[Path]:
    """Regular files under ``root``, not following symbolic links, without /proc and /sys."""
    for folder, dirs, files in os.walk(root):
        if Path(folder) == root:
            dirs[:] = [d for d in dirs if d not in ("proc", "sys", "dev")]
        for name in files:
            path = Path(folder, name)
            if path.is_file() and not path.is_symlink():
                yield path


def _short(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 80 else f"{text[:60]}... ({len(text)} characters)"

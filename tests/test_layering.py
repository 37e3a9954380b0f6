"""The numeric core imports no transport.

Every module of the core packages and their sub-packages (``common.mavlink.geo`` ...) is
imported in a fresh interpreter, and the test fails if zenoh or pymavlink ended up in
``sys.modules``. Transport adapters are recognised by the last part of their name
(zenoh/mavlink/runtime/cli/vehicle ...) or by living in ``common.transport``.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ADAPTER_WORDS = ("zenoh", "mavlink", "transport", "runtime", "cli", "vehicle", "launch", "process")


def core_modules() -> list[str]:
    mods = []
    for pkg in ("common", "actor", "sensor"):
        for f in sorted((ROOT / pkg).rglob("*.py")):
            parts = f.relative_to(ROOT).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            if any(w in parts[-1] for w in ADAPTER_WORDS) or "transport" in parts:
                continue
            mods.append(".".join(parts))
    return mods


def test_core_imports_no_transport() -> None:
    mods = core_modules()
    assert "common.grid" in mods and "common.params" in mods
    assert "common.mavlink.geo" in mods and "common.mavlink.endpoints" in mods
    code = (
        "import importlib, sys\n"
        f"for m in {mods!r}: importlib.import_module(m)\n"
        "bad = sorted(k for k in sys.modules if k.split('.')[0] in ('zenoh', 'pymavlink'))\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"core modules pulled in a transport: {out.stdout}"

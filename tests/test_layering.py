"""The package tree's imports only point down, and no import cycle exists.

The import graph is read from the source (:mod:`ast`): every ``import`` and ``from ...
import``, at module top, inside functions and under ``if TYPE_CHECKING:`` alike (a lazy
or type-only import is still a dependency). Each module belongs to one layer
(:data:`LAYERS`, first pattern that matches); an edge into a layer its layer may not use
is an upward import. Cycles are the strongly connected components of the module graph.
Both checks are tried on small synthetic graphs first, so that they are known to fail.
Separately, the numeric core is imported in a fresh interpreter and must not pull in
zenoh or pymavlink.
"""

from __future__ import annotations

import ast
import fnmatch
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("common", "actor", "sensor", "sim", "bench", "deploy")

# (layer, module patterns): the first layer whose pattern matches a module is its layer
LAYERS: list[tuple[str, tuple[str, ...]]] = [
    ("common.cli", ("common.cli.argtypes", "common.cli.lifecycle", "common.cli.runtime_args")),
    ("common.decoding", ("common.decoding", "common.decoding.*")),
    ("common.mavlink", ("common.mavlink", "common.mavlink.*")),
    ("common.transport", ("common.transport", "common.transport.*")),
    ("common.mission", ("common.mission", "common.mission.*")),
    ("common.core", ("common", "common.*")),
    ("actor", ("actor", "actor.*")),
    ("sensor", ("sensor", "sensor.*")),
    ("deploy.netns", ("deploy.netns*",)),  # the emulated hosts: a toolkit below sim
    ("deploy.container", ("deploy.container", "deploy.container.*")),
    ("sim", ("sim", "sim.*")),
    ("bench", ("bench", "bench.*")),
    ("deploy", ("deploy", "deploy.*")),  # the `tde` entry point and the deployment files
]
_COMMON = {"common.core", "common.decoding", "common.mavlink", "common.transport",
           "common.mission", "common.cli"}
# what each layer may import (besides itself)
ALLOWED: dict[str, set[str]] = {
    "common.core": set(),
    "common.decoding": {"common.core"},
    "common.mavlink": {"common.core"},
    "common.transport": {"common.core"},
    "common.mission": {"common.core", "common.decoding", "common.mavlink", "common.transport"},
    "common.cli": _COMMON,
    "actor": _COMMON,
    "sensor": _COMMON,
    "deploy.netns": _COMMON,
    "deploy.container": _COMMON | {"deploy.netns"},
    "sim": _COMMON | {"actor", "sensor", "deploy.netns"},
    "bench": _COMMON | {"actor", "sensor", "sim"},
    "deploy": _COMMON | {"actor", "sensor", "sim", "bench", "deploy.netns", "deploy.container"},
}


def layer_of(module: str) -> str:
    for layer, patterns in LAYERS:
        if any(fnmatch.fnmatchcase(module, p) for p in patterns):
            return layer
    raise AssertionError(f"{module} belongs to no layer: add it to LAYERS")


def modules(root: Path = ROOT) -> dict[str, tuple[Path, bool]]:
    """Every module of the packages: name -> (file, is a package's __init__)."""
    out = {}
    for pkg in PACKAGES:
        for f in sorted((root / pkg).rglob("*.py")):
            parts = f.relative_to(root).with_suffix("").parts
            is_pkg = parts[-1] == "__init__"
            out[".".join(parts[:-1] if is_pkg else parts)] = (f, is_pkg)
    return out


def import_graph(root: Path = ROOT) -> dict[str, set[str]]:
    """module -> the project modules it imports (``from pkg import mod`` counts as mod)."""
    mods = modules(root)

    def known(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {}
    for name, (path, is_pkg) in mods.items():
        targets: set[str | None] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets.update(known(a.name) for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    here = name.split(".") if is_pkg else name.split(".")[:-1]
                    up = here[: len(here) - node.level + 1]
                    base = ".".join([*up, *([node.module] if node.module else [])])
                for a in node.names:
                    sub = f"{base}.{a.name}"
                    targets.add(sub if sub in mods else known(base))
        graph[name] = {t for t in targets if t is not None and t != name}
    return graph


def upward_imports(graph: dict[str, set[str]]) -> list[str]:
    bad = []
    for src, targets in sorted(graph.items()):
        a = layer_of(src)
        for dst in sorted(targets):
            b = layer_of(dst)
            if b != a and b not in ALLOWED[a]:
                bad.append(f"{src} ({a}) imports {dst} ({b})")
    return bad


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph.get(w, ())))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    found.append(sorted(comp))
    return found


def test_the_checks_catch_an_upward_import_and_a_cycle() -> None:
    ok = {"common.grid": set(), "actor.planner": {"common.grid"},
          "sim.episode": {"actor.planner", "sensor.node"}, "sensor.node": {"common.grid"}}
    assert upward_imports(ok) == [] and cycles(ok) == []
    up = {**ok, "common.grid": {"sim.episode"}, "actor.planner": {"sensor.node"}}
    assert upward_imports(up) == [
        "actor.planner (actor) imports sensor.node (sensor)",
        "common.grid (common.core) imports sim.episode (sim)"]
    loop = {"a.x": {"a.y"}, "a.y": {"a.z"}, "a.z": {"a.x"}, "b": {"a.x"}, "c": {"c2"},
            "c2": {"c"}}
    assert cycles(loop) == [["a.x", "a.y", "a.z"], ["c", "c2"]]


def test_the_graph_sees_lazy_type_only_and_relative_imports(tmp_path) -> None:
    pkg = tmp_path / "common"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from common import b\n")
    (pkg / "b.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                              "    from common.c import X\n")
    (pkg / "c.py").write_text("from . import a\nimport numpy\n")
    g = import_graph(tmp_path)
    assert g == {"common": set(), "common.a": {"common.b"}, "common.b": {"common.c"},
                 "common.c": {"common.a"}}
    assert cycles(g) == [["common.a", "common.b", "common.c"]]


def test_imports_only_point_down() -> None:
    graph = import_graph()
    assert {"common.grid", "actor.rounds", "sim.episode", "deploy.main"} <= graph.keys()
    assert upward_imports(graph) == []


def test_there_is_no_import_cycle() -> None:
    assert cycles(import_graph()) == []


# -- the numeric core imports no transport ------------------------------------------
ADAPTER_WORDS = ("zenoh", "mavlink", "transport", "runtime", "cli", "vehicle", "launch", "process")


def core_modules() -> list[str]:
    """Modules of common/actor/sensor that are not adapters (by the last part of their
    name, or living in common.transport)."""
    mods = []
    for name in modules():
        parts = name.split(".")
        if parts[0] not in ("common", "actor", "sensor"):
            continue
        if any(w in parts[-1] for w in ADAPTER_WORDS) or "transport" in parts:
            continue
        mods.append(name)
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

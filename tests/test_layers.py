"""The import-graph contract of the layout (README "Layout", SPEC §1).

Every import of every module — at the top or inside a function — is an edge. The test
fails when a layer imports what it must not, or when modules import each other in a
cycle. It reads the sources (``ast``), so it needs neither bpy nor pymeshlab.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: Source folder of each top-level package (``meshmark`` is installed from ``core/``).
PACKAGES = {"meshmark": ROOT / "core", "meshlab_filters": ROOT / "meshlab_filters",
            "blender_addon": ROOT / "blender_addon"}

#: Layer of a module, from its dotted name (first match wins).
LAYERS = (("meshmark.evaluation", "evaluation"), ("meshmark.registry", "registry"),
          ("meshmark.report", "report"), ("meshmark", "library"), ("meshlab_filters", "meshlab"),
          ("blender_addon", "blender"))

#: Which of our layers each layer may import.
MAY_IMPORT = {
    "library": {"library"},
    "evaluation": {"library", "evaluation"},
    "registry": {"library", "registry"},
    "report": {"library", "evaluation", "report"},
    "meshlab": {"library", "evaluation", "registry", "report", "meshlab"},
    "blender": {"blender"},  # the core comes in through core_loader, never by name
}

#: Third-party packages each layer may import (the standard library is always allowed).
THIRD_PARTY = {
    # pxr (usd-core) only in meshmark.formats.usd_child, a script run in a child process
    "library": {"numpy", "scipy", "pymetis", "threadpoolctl", "pygltflib", "pxr"},
    "evaluation": {"numpy", "scipy"},
    "registry": {"numpy", "scipy"},
    "report": {"numpy", "matplotlib", "jinja2"},
    "meshlab": {"numpy", "scipy", "pymeshlab", "threadpoolctl", "matplotlib", "dask",
                "distributed", "tqdm"},
    "blender": {"bpy", "numpy", "tomllib"},
}


def layer_of(module: str) -> str | None:
    for prefix, layer in LAYERS:
        if module == prefix or module.startswith(prefix + "."):
            return layer
    return None


def modules() -> dict[str, Path]:
    """Dotted name -> file of every module of the three packages."""
    out = {}
    for package, folder in PACKAGES.items():
        for path in sorted(folder.rglob("*.py")):
            if "__pycache__" in path.parts:
                continue
            parts = list(path.relative_to(folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join([package, *parts])] = path
    return out


def imports_of(name: str, path: Path, known: set[str]) -> set[str]:
    """Modules ``name`` imports (resolved, our modules to the deepest known one)."""
    is_package = path.name == "__init__.py"
    base = name.split(".") if is_package else name.split(".")[:-1]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = base[: len(base) - node.level + 1]
                mod = ".".join(anchor + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            # ``from pkg import sub`` imports the module pkg.sub when there is one
            targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in known else mod
                       for a in node.names]
        else:
            continue
        for t in targets:
            while t not in known and "." in t and t.split(".")[0] in PACKAGES:
                t = t.rsplit(".", 1)[0]
            found.add(t)
    found.discard(name)
    return found


GRAPH = {name: imports_of(name, path, set(modules())) for name, path in modules().items()}


def crossings(name: str, targets: set[str]) -> list[str]:
    """What module ``name`` imports from ``targets`` that its layer must not."""
    layer = layer_of(name)
    bad = []
    for target in sorted(targets):
        top = target.split(".")[0]
        other = layer_of(target)
        if other is not None:
            if other not in MAY_IMPORT[layer]:
                bad.append(f"{target} (layer {other})")
        elif top in sys.stdlib_module_names or top == "__future__":
            continue
        elif top not in THIRD_PARTY[layer]:
            bad.append(f"{target} (third-party)")
    return bad


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative)."""
    ours = {n: sorted(t for t in ts if t in graph) for n, ts in graph.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    for root in sorted(ours):
        if root in index:
            continue
        work = [(root, 0)]
        while work:
            v, i = work.pop()
            if i == 0:
                index[v] = low[v] = len(index)
                stack.append(v)
                on_stack.add(v)
            if i < len(ours[v]):
                work.append((v, i + 1))
                w = ours[v][i]
                if w not in index:
                    work.append((w, 0))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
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
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[v])
    return found


@pytest.mark.parametrize("name", sorted(GRAPH))
def test_module_imports_only_what_its_layer_may(name: str) -> None:
    bad = crossings(name, GRAPH[name])
    assert not bad, f"{name} ({layer_of(name)}) must not import: {', '.join(bad)}"


def test_no_import_cycles() -> None:
    """A package's ``__init__`` importing its own sub-modules is no cycle, unless one of
    them imports the package back."""
    assert not cycles(GRAPH), f"import cycles: {cycles(GRAPH)}"


def test_the_checks_catch_a_crossing_and_a_cycle() -> None:
    assert crossings("meshmark.mesh", {"meshmark.evaluation.attacks", "numpy", "os"}) == [
        "meshmark.evaluation.attacks (layer evaluation)"]
    assert crossings("meshmark.mesh", {"pymeshlab"}) == ["pymeshlab (third-party)"]
    assert crossings("meshmark.registry.store", {"meshlab_filters.io"})
    assert crossings("blender_addon.api", {"meshlab_filters.io"})
    assert not crossings("meshlab_filters.cli", {"meshmark.registry", "pymeshlab"})
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(graph) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []
    assert "meshmark.watermark" in GRAPH["meshmark"], "the graph lost the package's imports"


def test_no_source_file_is_longer_than_the_layout_allows() -> None:
    long = [f"{p.relative_to(ROOT)} ({n} lines)" for p in modules().values()
            if (n := len(p.read_text(encoding="utf-8").splitlines())) > 600]
    assert not long, f"split these by role: {long}"

"""The package's layers: a module imports only from its own layer or a lower one, and
no two modules import each other, not even inside a function.

The layers, lowest first, are those of ``docs/development/layout.md``. An entry
point (``__main__``) may import anything.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = [
    (
        "base",
        ["formation_blocks._version", "formation_blocks._compat", "formation_blocks._quiet_start"],
    ),
    ("core", ["formation_blocks.core"]),
    ("engine", ["formation_blocks.engine"]),
    ("blocks", ["formation_blocks.blocks"]),
    ("metrics", ["formation_blocks.metrics"]),
    ("network", ["formation_blocks.network"]),
    ("formation", ["formation_blocks.formation", "formation_blocks.fleet"]),
    ("run", ["formation_blocks.bounds", "formation_blocks.run"]),
    ("scenario", ["formation_blocks.scenario"]),
    ("sweeps", ["formation_blocks.sweeps"]),
    ("viz", ["formation_blocks.viz"]),
    ("api", ["formation_blocks"]),
    ("studies", ["formation_blocks.analysis"]),
]


def layer_of(module: str) -> int:
    """Index in :data:`LAYERS` of the most specific prefix of ``module``."""
    best, length = None, -1
    for i, (_, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            if (module == p or module.startswith(p + ".")) and len(p) > length:
                best, length = i, len(p)
    assert best is not None, f"{module} is in no layer: add it to LAYERS"
    return best


def _modules() -> dict[str, Path]:
    out = {}
    for folder, name in (
        (ROOT / "formation_blocks", "formation_blocks"),
        (ROOT / "analysis", "formation_blocks.analysis"),
    ):
        for path in folder.rglob("*.py"):
            parts = path.relative_to(folder).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join((name, *parts))] = path
    return out


MODULES = _modules()


def _imports(module: str, path: Path) -> set[str]:
    """Every formation_blocks module that ``module`` imports, at any depth of its code."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                parts = parts[: len(parts) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            names = [
                f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names
            ]
        else:
            continue
        for name in names:
            while name and name not in MODULES:
                name = name.rpartition(".")[0]
            if name and name != module:
                found.add(name)
    return found


GRAPH = {m: _imports(m, p) for m, p in MODULES.items()}


def test_every_module_is_in_a_layer():
    for module in MODULES:
        layer_of(module)


@pytest.mark.parametrize("module", sorted(m for m in MODULES if not m.endswith("__main__")))
def test_no_upward_import(module):
    mine = layer_of(module)
    upward = sorted(
        f"{target} ({LAYERS[layer_of(target)][0]})"
        for target in GRAPH[module]
        if layer_of(target) > mine and target != "formation_blocks"
    )
    assert not upward, f"{module} ({LAYERS[mine][0]}) imports upward: {', '.join(upward)}"


def test_no_module_imports_the_package_root():
    """``formation_blocks/__init__`` is the public API on top: the library never goes through it."""
    offenders = sorted(
        m
        for m, targets in GRAPH.items()
        if "formation_blocks" in targets and layer_of(m) < layer_of("formation_blocks")
    )
    assert not offenders, f"import the module itself, not formation_blocks: {offenders}"


def _cycles() -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in GRAPH.get(v, ()):
            if w.endswith("__main__") or w not in GRAPH:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in GRAPH:
        if v not in index and not v.endswith("__main__"):
            visit(v)
    return out


def test_no_import_cycles():
    graph_without_packages = [
        c for c in _cycles() if not all(MODULES[m].name == "__init__.py" or True for m in c) or c
    ]
    assert not graph_without_packages, "import cycles: " + "; ".join(
        " <-> ".join(c) for c in graph_without_packages
    )


def test_the_checker_sees_an_upward_import():
    """The check can fail: a core module importing a block is found."""
    GRAPH["formation_blocks.core.diagram"].add("formation_blocks.blocks.vehicle")
    try:
        with pytest.raises(AssertionError, match="imports upward"):
            test_no_upward_import("formation_blocks.core.diagram")
    finally:
        GRAPH["formation_blocks.core.diagram"].discard("formation_blocks.blocks.vehicle")


FLAT = ("vehicle_model", "_symbolic", "experiment", "diagram_view.drawing")


def fresh_imports(folder, run) -> dict[str, str]:
    """Old name -> the warning a fresh process gets importing it: one process for all, a
    background job (tests/background_jobs.py)."""
    import sys

    code = (
        "import warnings, importlib, sys\n"
        "warnings.simplefilter('error', DeprecationWarning)\n"
        "import formation_blocks\n"
        "before = set(sys.modules)\n"
        f"for old in {FLAT!r}:\n"
        "    for name in set(sys.modules) - before:\n"
        "        del sys.modules[name]  # each import as if first\n"
        "    try:\n"
        "        importlib.import_module('formation_blocks.' + old)\n"
        "    except DeprecationWarning as w:\n"
        "        print(old, '|', w)\n"
        "    else:\n"
        "        print(old, '|')\n"
    )
    out = run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return dict(line.split(" | ", 1) for line in out.stdout.splitlines() if " | " in line)


@pytest.mark.background(job=fresh_imports)
@pytest.mark.parametrize("old", FLAT)
def test_the_flat_layout_still_imports_with_a_warning(old, background):
    import importlib
    import sys

    from formation_blocks._compat import new_name

    new = new_name(f"formation_blocks.{old}")
    # the first moved part
    assert new_name(f"formation_blocks.{old.split('.')[0]}") in background[old]
    with pytest.warns(DeprecationWarning, match="is now formation_blocks"):
        sys.modules.pop(f"formation_blocks.{old}", None)
        module = importlib.import_module(f"formation_blocks.{old}")
    assert module is importlib.import_module(new)


def test_old_attributes_of_the_package_are_the_moved_modules():
    import formation_blocks as fb

    with pytest.warns(DeprecationWarning, match="blocks.shapes"):
        assert fb.shapes.circle is fb.circle
    with pytest.raises(AttributeError, match="no_such_module"):
        fb.no_such_module  # noqa: B018


def test_every_class_name_is_unique():
    """Two classes of one name (two ``LinkSettings``) make errors and docs ambiguous."""
    seen: dict[str, str] = {}
    twice = []
    for module, path in MODULES.items():
        for node in ast.parse(path.read_text(encoding="utf-8")).body:
            if isinstance(node, ast.ClassDef):
                if node.name in seen:
                    twice.append(f"{node.name}: {seen[node.name]} and {module}")
                seen[node.name] = module
    assert not twice, "; ".join(twice)


def test_python_control_private_attributes_are_used_in_one_module():
    from formation_blocks.core.ctcompat import PRIVATE

    users = sorted(
        f"{module}: .{node.attr}"
        for module, path in MODULES.items()
        if module != "formation_blocks.core.ctcompat"
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8")))
        if isinstance(node, ast.Attribute) and node.attr in PRIVATE
    )
    assert not users, f"go through formation_blocks.core.ctcompat: {users}"

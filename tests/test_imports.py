"""Imports point one way, so that a room can be read without the rooms above it: core <- builders, judges, baselines <- leaderboard and the CLI.

The graph is read from the source with `ast` (nothing is imported), every import counted: at the
top of a module, inside a function (the lazy imports of optional dependencies) and
`importlib.import_module("moral_bench...")` with a literal name. Layers:

- core: moral_bench/*.py and moral_bench/metrics (truth, physics, render, parsing, metrics, the
  dataset reader, scoring, results, the contracts' readers); imports only the core;
- stages: builders/, judges/, baselines/ (installed as moral_bench.builders, ...); each imports the
  core and its own folder, never a sibling stage;
- edges: leaderboard/, moral_bench/cli and the demo (which drives every stage); anything below.

No module imports itself through a chain (no cycles), lazy imports included: a lazy cycle is the
same knot, only untied at run time. Imports under `if TYPE_CHECKING:` are annotations only and
do not count.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = {  # pyproject's package-dir: folder -> installed package
    "moral_bench": "moral_bench",
    "builders": "moral_bench.builders",
    "judges": "moral_bench.judges",
    "baselines": "moral_bench.baselines",
    "leaderboard": "moral_bench.leaderboard",
    "schemas": "moral_bench.schemas",
}
STAGES = ("moral_bench.builders", "moral_bench.judges", "moral_bench.baselines")
EDGES = ("moral_bench.leaderboard", "moral_bench.cli", "moral_bench.demo", "moral_bench.__main__")

ALLOWED: dict[tuple[str, str], str] = {}
"""(importer, imported) -> why an edge against the direction is tolerated for now. Empty: none is
(scoring takes its judge from the CLI instead of importing it)."""
ALLOWED_CYCLES: dict[frozenset[str], str] = {}
"""Pairs of modules importing each other that are tolerated for now, each naming its owner. Empty:
both engines import builders/worker.py instead of each other."""


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT)
    package = FOLDERS[rel.parts[0]]
    parts = [*package.split("."), *rel.parts[1:]]
    parts[-1] = parts[-1].removesuffix(".py")
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def modules() -> dict[str, Path]:
    """Every module of the package (the mapped folders), by installed name."""
    out = {}
    for folder in FOLDERS:
        for path in sorted((ROOT / folder).rglob("*.py")):
            if "__pycache__" not in path.parts:
                out[_module_name(path)] = path
    return out


def _resolve(name: str, known: dict[str, Path]) -> str | None:
    """The package module `name` refers to (a `from a.b import c` may name module a.b.c or a
    name in a.b); None outside the package."""
    while name and name not in known:
        name = name.rpartition(".")[0]
    return name or None


def imports(module: str, path: Path, known: dict[str, Path]) -> set[str]:
    """The package modules `module` imports, anywhere in its source."""
    tree = ast.parse(path.read_text("utf-8"), filename=str(path))
    is_package = path.name == "__init__.py"
    base = module if is_package else module.rpartition(".")[0]
    names: list[str] = []
    typing_only = {  # `if TYPE_CHECKING:` blocks: annotations, never run
        id(n)
        for block in ast.walk(tree)
        if isinstance(block, ast.If) and "TYPE_CHECKING" in ast.unparse(block.test)
        for stmt in block.body
        for n in ast.walk(stmt)
    }
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = base.rsplit(".", node.level - 1)[0] if node.level > 1 else base
                prefix = f"{anchor}.{node.module}" if node.module else anchor
            else:
                prefix = node.module or ""
            names += [f"{prefix}.{alias.name}" for alias in node.names]
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and node.func.attr == "import_module"
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            names.append(node.args[0].value)
    out = {_resolve(n, known) for n in names if n.split(".")[0] == "moral_bench"}
    return {m for m in out if m is not None and m != module}


def graph() -> dict[str, set[str]]:
    known = modules()
    return {m: imports(m, p, known) for m, p in known.items()}


def layer(module: str) -> str:
    if any(module == e or module.startswith(e + ".") for e in EDGES):
        return "edge"
    for stage in STAGES:
        if module == stage or module.startswith(stage + "."):
            return stage
    return "core"


def test_the_walk_sees_the_package():
    g = graph()
    # a sample of known edges, top-level and lazy, so the walk cannot silently see nothing
    assert "moral_bench.records" in g["moral_bench.truth"]
    assert "moral_bench.models" in g["moral_bench.judges.backends"]  # lazy, inside a function
    assert "moral_bench.results" in g["moral_bench.judges.verdicts"]
    assert len(g) > 90


def test_imports_point_one_way():
    wrong = []
    for module, targets in sorted(graph().items()):
        here = layer(module)
        for target in sorted(targets):
            there = layer(target)
            if (module, target) in ALLOWED:
                continue
            if here == "core" and there != "core":
                wrong.append(f"core {module} imports {target} ({there})")
            elif here in STAGES and there not in ("core", here):
                wrong.append(f"{module} imports {target}: stage {here} reaches into {there}")
    assert wrong == []


def test_no_import_cycles():
    g = graph()
    for pair in ALLOWED_CYCLES:  # an allowance outlives its cycle: drop it
        a, b = sorted(pair)
        assert a in g[b] and b in g[a], f"{a} and {b} no longer import each other: remove the allowance"
    state: dict[str, int] = {}  # 1 on the path, 2 done
    cycles: list[list[str]] = []

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(g[node]):
            if state.get(nxt) == 1:
                cycles.append([*path[path.index(nxt) :], nxt])
            elif nxt not in state:
                visit(nxt, path)
        path.pop()
        state[node] = 2

    for node in sorted(g):
        if node not in state:
            visit(node, [])
    # a package's __init__ importing its own submodules is no knot
    real = [
        c
        for c in cycles
        if not all(m == c[0] or m.startswith(c[0] + ".") for m in c[1:-1])
        and frozenset(c) not in ALLOWED_CYCLES
    ]
    assert [" -> ".join(c) for c in real] == []


def test_metrics_and_truth_types_do_not_need_the_pyarrow_reader():
    # metrics are pure functions over typed truth (moral_bench.records), not over the reader
    g = graph()
    pure = [m for m in g if m.startswith("moral_bench.metrics")] + ["moral_bench.records"]
    assert {m: sorted(g[m] & {"moral_bench.dataset"}) for m in pure} == {m: [] for m in pure}

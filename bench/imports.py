"""The import graph of the product packages, and the one direction it must run.

    python -m bench.imports            # prints the package graph; exit 1 on a wrong arrow

Layers, bottom up (a module may import its own layer's package and the layers below, never
above; packages of one layer do not import each other):

    0  pneuleg_jax                       the model core: reads no files, knows no command line
    1  data                              rig data: logs, sensors, the parameter/gains files
    2  identify, tune, pneuleg.firmware  the tools built on the model and the data
    3  pneuleg                           the command line, reports, figures, the demo

Every ``import`` and ``from ... import`` is read from the source (function-local ones too, so a
late import cannot hide an upward arrow); ``importlib.import_module`` is refused outright. A
cycle between modules is refused as well.
"""

from __future__ import annotations

import ast
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

LAYERS: dict[str, int] = {
    "pneuleg_jax": 0,
    "data": 1,
    "identify": 2,
    "tune": 2,
    "pneuleg.firmware": 2,
    "pneuleg": 3,
}
"""Unit (package, or a module given its own layer) -> layer."""


def unit(module: str) -> str | None:
    """The :data:`LAYERS` unit a dotted module name belongs to (longest prefix), or ``None``
    for anything outside the product (the standard library, jax, bench, tests)."""
    best = None
    for name in LAYERS:
        if (module == name or module.startswith(name + ".")) and (
            best is None or len(name) > len(best)
        ):
            best = name
    return best


def module_name(path: Path, root: Path = ROOT) -> str:
    rel = path.relative_to(root).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports_of(
    path: Path, known: set[str], root: Path = ROOT
) -> tuple[list[tuple[str, int]], list[int]]:
    """``([(imported module, line)], [lines calling import_module])`` of one source file;
    relative imports resolved against the file's package; ``known``: the product's modules."""
    tree = ast.parse(path.read_text(), str(path))
    me = module_name(path, root)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    found: list[tuple[str, int]] = []
    dynamic: list[int] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            # ``from pkg import sub`` names a submodule where one exists, else a name in pkg
            for a in node.names:
                sub = f"{mod}.{a.name}"
                found.append((sub if sub in known else mod, node.lineno))
        elif isinstance(node, ast.Call):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
            if name == "import_module":
                dynamic.append(node.lineno)
    return found, dynamic


def product_files(root: Path = ROOT) -> list[Path]:
    roots = {name.split(".")[0] for name in LAYERS}
    return sorted(p for r in roots for p in (root / r).rglob("*.py"))


def check(root: Path = ROOT) -> tuple[list[str], dict[tuple[str, str], int]]:
    """``(problems, package graph edges with counts)`` for the tree at ``root``."""
    modules = {module_name(p, root): p for p in product_files(root)}
    problems: list[str] = []
    edges: dict[tuple[str, str], int] = defaultdict(int)
    graph: dict[str, set[str]] = defaultdict(set)
    for me, path in modules.items():
        src = unit(me)
        found, dynamic = imports_of(path, set(modules), root)
        for line in dynamic:
            problems.append(f"{path.relative_to(root)}:{line}: importlib.import_module")
        for mod, line in found:
            dst = unit(mod)
            if dst is None or src is None:
                continue
            if mod in modules:
                graph[me].add(mod)
            if dst == src:
                continue
            edges[(src, dst)] += 1
            if LAYERS[dst] >= LAYERS[src]:
                where = "up" if LAYERS[dst] > LAYERS[src] else "sideways"
                problems.append(
                    f"{path.relative_to(root)}:{line}: imports {mod} ({where}: {src} is layer "
                    f"{LAYERS[src]}, {dst} layer {LAYERS[dst]})"
                )
    problems += [f"import cycle: {' -> '.join(c)}" for c in _cycles(graph)]
    return problems, dict(edges)


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle per strongly connected component with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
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

    sys.setrecursionlimit(10000)
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def main() -> int:
    problems, edges = check()
    print("package graph (importer -> imported: import statements)")
    for (src, dst), n in sorted(edges.items(), key=lambda e: (-LAYERS[e[0][0]], e[0])):
        print(f"  {src} (layer {LAYERS[src]}) -> {dst} (layer {LAYERS[dst]}): {n}")
    for line in problems:
        print(f"WRONG: {line}")
    print("ok: one direction, no cycles" if not problems else f"{len(problems)} wrong arrows")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())

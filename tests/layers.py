"""The import graph of pbcal, read from the source with ``ast`` (nothing is imported).

    .venv/bin/python tests/layers.py [ROOT]

prints the number of top-level modules of graphs/, every import between the rooms (layers)
below, the import cycles between modules (function-level imports included: an import
inside a function hides a cycle, it does not break it), the function-level imports
inside pbcal, and every import against the layer order. tests/test_layers.py asserts that
there is no cycle and no import against the order. Imports under a module-level ``if
TYPE_CHECKING:`` are read like any other: they never run, but a module that names another's
types depends on it as much as one that calls it, so they make cycles and break the order
too (the shared piece moves down a layer instead).

The layers, lowest first; a module may import its own layer and any layer below it:

    factors, measure        what one measurement says (no files, no other pbcal package)
    scenarios               where data comes from (sensors, geodesy, simulation, readers)
    graphs.adjustment       parameter identity, the assembler, the solve step, its result, units
    graphs.builders         orientation, calibration, strip, product: configurations of it
    graphs.analysis         reliability, uncertainty, pre-analysis
    graphs.output           results.json, reports, plots, progress
    graphs.history          the calibration history
    graphs.jobs             job files: schema, inputs, images, load, write
    graphs.products         solved models of a result folder: locate, export
    graphs.experiments      the studies of the two papers and the simulated jobs
    graphs.service          the service around `pbcal run`: archives, tokens, jobs on Dask, HTTP
    graphs.cli              the command line
"""

from __future__ import annotations

import ast
import sys
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

PACKAGES = {"factors": "factors", "measure": "measure", "scenarios": "scenarios", "graphs": "graphs"}
LAYERS: tuple[tuple[str, ...], ...] = (
    ("factors", "measure"), ("scenarios",), ("graphs.adjustment",), ("graphs.builders",), ("graphs.analysis",),
    ("graphs.output",), ("graphs.history",), ("graphs.jobs",), ("graphs.products",), ("graphs.experiments",),
    ("graphs.service",), ("graphs.cli", "graphs"))
# factors and measure share the lowest layer but must not import each other
ISOLATED = {("factors", "measure"), ("measure", "factors")}


@dataclass
class Graph:
    modules: dict[str, Path] = field(default_factory=dict)         # "graphs.adjustment.keys" -> file
    edges: dict[str, set[str]] = field(default_factory=lambda: defaultdict(set))
    lazy: set[tuple[str, str, int]] = field(default_factory=set)    # (module, imported, line) inside a function


def module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _resolve(g: Graph, name: str) -> str | None:
    """The pbcal module an import names (its longest known prefix)."""
    while name and name not in g.modules:
        name = name.rpartition(".")[0]
    return name or None


def _is_type_checking(node: ast.stmt) -> bool:
    """`if TYPE_CHECKING:` (or `if typing.TYPE_CHECKING:`)."""
    return isinstance(node, ast.If) and (
        (isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING")
        or (isinstance(node.test, ast.Attribute) and node.test.attr == "TYPE_CHECKING"))


def _imported(g: Graph, mod: str, target: str) -> list[str]:
    """The modules an import of `target` runs: the target and every package above it that
    is not already a package of `mod` (importing a.b.c runs a/b/__init__.py first)."""
    parts = target.split(".")
    out = [target]
    for i in range(len(parts) - 1, 0, -1):
        pkg = ".".join(parts[:i])
        if pkg in g.modules and pkg != mod and not mod.startswith(pkg + "."):
            out.append(pkg)
    return out


def read_graph(root: Path) -> Graph:
    g = Graph()
    for d in PACKAGES:
        for p in sorted((root / d).rglob("*.py")):
            g.modules[module_name(root, p)] = p
    for mod, p in g.modules.items():
        tree = ast.parse(p.read_text(), str(p))
        is_pkg = p.name == "__init__.py"
        top = {id(n) for n in tree.body}
        typing_only = {id(n) for b in tree.body if _is_type_checking(b) for n in ast.walk(b)}
        for node in ast.walk(tree):
            targets: list[str] = []
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
                    base = base[:len(base) - (node.level - 1)] if node.level > 1 else base
                    stem = ".".join(base + ([node.module] if node.module else []))
                else:
                    if not (node.module or "").startswith("pbcal."):
                        continue
                    stem = node.module.removeprefix("pbcal.")
                targets = [f"{stem}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [a.name.removeprefix("pbcal.") for a in node.names if a.name.startswith("pbcal.")]
            for t in targets:
                r = _resolve(g, t)
                if r is None or r == mod:
                    continue
                for r in _imported(g, mod, r):
                    g.edges[mod].add(r)
                    if id(node) not in top and id(node) not in typing_only:
                        g.lazy.add((mod, r, node.lineno))
    return g


def layer_of(mod: str) -> int:
    parts = mod.split(".")
    for name in (".".join(parts[:2]), parts[0]):
        for i, names in enumerate(LAYERS):
            if name in names:
                return i
    raise KeyError(mod)


def room_of(mod: str) -> str:
    parts = mod.split(".")
    return ".".join(parts[:2]) if parts[0] == "graphs" and len(parts) > 2 else parts[0] if parts[0] != "graphs" \
        else mod


def against_layers(g: Graph) -> list[tuple[str, str]]:
    bad = []
    for a, bs in g.edges.items():
        for b in bs:
            if layer_of(b) > layer_of(a) or (room_of(a), room_of(b)) in ISOLATED:
                bad.append((a, b))
    return sorted(bad)


def cycles(g: Graph) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in g.edges.get(v, ()):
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
    for v in sorted(g.modules):
        if v not in index:
            visit(v)
    return out


def top_level_modules(root: Path) -> list[str]:
    return sorted(p.name for p in (root / "graphs").glob("*.py"))


def main(argv: list[str]) -> int:
    root = Path(argv[0]) if argv else Path(__file__).resolve().parent.parent
    g = read_graph(root)
    tops = top_level_modules(root)
    print(f"graphs/: {len(tops)} top-level modules ({', '.join(tops)}), "
          f"{sum(1 for m in g.modules if m.startswith('graphs.'))} modules in all")
    rooms: dict[tuple[str, str], int] = defaultdict(int)
    for a, bs in g.edges.items():
        for b in bs:
            if room_of(a) != room_of(b):
                rooms[room_of(a), room_of(b)] += 1
    print("imports between rooms (count):")
    for (a, b), n in sorted(rooms.items()):
        print(f"  {a} -> {b}: {n}")
    cyc = cycles(g)
    print(f"cycles: {len(cyc)}")
    for c in cyc:
        print("  " + " <-> ".join(c))
    print(f"function-level imports inside pbcal: {len({(a, line) for a, _, line in g.lazy})} statements")
    for a, b, line in sorted(g.lazy):
        if not any(a2 == a and l2 == line and b2.startswith(b + ".") for a2, b2, l2 in g.lazy):   # a.b.c, not a.b too
            print(f"  {g.modules[a].relative_to(root)}:{line} -> {b}")
    try:
        bad = against_layers(g)
    except KeyError as e:
        print(f"imports against the layers: not judged ({e.args[0]} is in no layer)")
        return 1
    print(f"imports against the layers: {len(bad)}")
    for a, b in bad:
        print(f"  {a} -> {b}")
    return 1 if cyc or bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

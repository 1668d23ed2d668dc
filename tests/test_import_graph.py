"""The import graph of gsj/: no module cycle, no package cycle, the layers in order, no CLI in the library.

The graph is read from the source with ``ast`` (nothing is imported): every ``import gsj.x``,
``from gsj.x import y`` and relative import, at module level and inside functions alike (a
function-level import that closes a circle is still a circle, only a hidden one). ``from
gsj.x import y`` is an edge to ``gsj.x.y`` when that is a module, else to ``gsj.x``.

A package is the first component under gsj/ (``gsj.world.render`` -> ``world``); a top-level
module (``gsj.atomic``, ``gsj.errors``, ``gsj.supervise``, ``gsj.demo``, ...) is its own.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

GSJ = Path(__file__).resolve().parents[1] / "gsj"

#: The layers, top (imported by everything below) to bottom (imports what is above it); a
#: package imports only from the packages above it in this list (DESIGN.md's "Layout").
#: UTILITIES may be imported from any layer and import only each other.
LAYERS = ("geometry", "graspnet", "world", "grasps", "labels", "models", "estimators", "rects", "labelling",
          "records", "train", "eval", "supervise", "cli", "demo")
UTILITIES = ("gsj", "errors", "atomic", "configlib", "beamlib", "testhooks", "commands")
#: Modules that may import gsj.cli: the CLI itself and the demo (the one layer above it).
CLI_IMPORTERS = ("gsj.cli", "gsj.demo")


def module_names(root: Path = GSJ) -> dict[str, tuple[Path, bool]]:
    """{dotted name: (file, is a package __init__)} of every .py file under ``root``."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root.parent).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        if is_pkg:
            parts = parts[:-1]
        out[".".join(parts)] = (path, is_pkg)
    return out


def import_graph(root: Path = GSJ, extra: dict[str, str] | None = None) -> dict[str, dict[str, int]]:
    """{module: {imported gsj module: first line}}; ``extra`` {module: source} replaces files (tests)."""
    modules = module_names(root)

    def resolve(name: str) -> str | None:
        parts = name.split(".")
        while parts:
            if ".".join(parts) in modules:
                return ".".join(parts)
            parts.pop()
        return None

    graph: dict[str, dict[str, int]] = {}
    for mod, (path, is_pkg) in modules.items():
        source = (extra or {}).get(mod, None)
        tree = ast.parse(path.read_text() if source is None else source, str(path))
        package = mod.split(".") if is_pkg else mod.split(".")[:-1]
        edges: dict[str, int] = {}
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package[:len(package) - (node.level - 1)]
                    name = ".".join(base + ([node.module] if node.module else []))
                else:
                    name = node.module or ""
                targets = [f"{name}.{a.name}" if f"{name}.{a.name}" in modules else name for a in node.names]
            else:
                continue
            for t in targets:
                if t == "gsj" or t.startswith("gsj."):
                    r = resolve(t)
                    if r is not None and r != mod:
                        edges.setdefault(r, node.lineno)
        graph[mod] = edges
    return graph


def package_of(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "gsj"


def package_graph(graph) -> dict[str, dict[str, str]]:
    """{package: {imported package: 'module -> module' of one edge that makes it}}."""
    out: dict[str, dict[str, str]] = {}
    for a, edges in sorted(graph.items()):
        pa = package_of(a)
        out.setdefault(pa, {})
        for b in sorted(edges):
            pb = package_of(b)
            if pa != pb:
                out[pa].setdefault(pb, f"{a} -> {b} (line {edges[b]})")
    return out


def find_cycle(graph) -> list[str] | None:
    """One cycle [a, b, ..., a] of a directed graph {node: iterable of nodes}, or None."""
    WHITE, GREY, BLACK = 0, 1, 2
    colour = {n: WHITE for n in graph}
    for start in sorted(graph):
        if colour[start] != WHITE:
            continue
        stack = [(start, iter(sorted(graph[start])))]
        path = [start]
        colour[start] = GREY
        while stack:
            node, children = stack[-1]
            for child in children:
                if colour.get(child, WHITE) == GREY:
                    return path[path.index(child):] + [child]
                if colour.get(child, WHITE) == WHITE and child in graph:
                    colour[child] = GREY
                    path.append(child)
                    stack.append((child, iter(sorted(graph[child]))))
                    break
            else:
                colour[node] = BLACK
                path.pop()
                stack.pop()
    return None


def _module_cycle_message(graph) -> str | None:
    cycle = find_cycle(graph)
    if cycle is None:
        return None
    steps = [f"{a} -> {b} (line {graph[a][b]})" for a, b in zip(cycle, cycle[1:])]
    return "module cycle: " + "; ".join(steps)


def _package_cycle_message(graph) -> str | None:
    pg = package_graph(graph)
    cycle = find_cycle(pg)
    if cycle is None:
        return None
    return "package cycle: " + " -> ".join(cycle) + "; made by " + "; ".join(
        pg[a][b] for a, b in zip(cycle, cycle[1:]))


@pytest.fixture(scope="module")
def graph():
    return import_graph()


def test_the_graph_sees_every_kind_of_import(graph):
    # the graph is only as good as its parser: module level, function level, relative, `import a.b`
    src = ("import gsj.world.render\n"
           "from gsj import graspnet\n"
           "def f():\n"
           "    from gsj.labels.dense import grid_rotations\n"
           "    from . import iou\n"
           "    from .. import atomic\n")
    g = import_graph(extra={"gsj.rects.augment": src})
    assert set(g["gsj.rects.augment"]) == {"gsj.world.render", "gsj.graspnet", "gsj.labels.dense",
                                           "gsj.rects.iou", "gsj.atomic"}
    assert "gsj.graspnet.layout" in graph["gsj.graspnet"]        # a package's __init__ is a module too


def test_no_module_cycle(graph):
    message = _module_cycle_message(graph)
    assert message is None, message


def test_no_package_cycle(graph):
    message = _package_cycle_message(graph)
    assert message is None, message


def test_packages_import_only_the_layers_above_them(graph):
    known = set(LAYERS) | set(UTILITIES)
    pg = package_graph(graph)
    assert set(pg) <= known, f"packages in no layer (add them to LAYERS or UTILITIES): {sorted(set(pg) - known)}"
    bad = []
    for a, deps in sorted(pg.items()):
        for b, edge in sorted(deps.items()):
            if a in UTILITIES:
                ok = b in UTILITIES
            else:
                ok = b in UTILITIES or LAYERS.index(b) < LAYERS.index(a)
            if not ok:
                bad.append(f"{a} imports {b}: {edge}")
    assert not bad, "imports against the layer order " + " < ".join(LAYERS) + ":\n" + "\n".join(bad)


def _cli_imports(graph) -> list[str]:
    return [f"{a} -> {b} (line {line})" for a, edges in sorted(graph.items()) for b, line in sorted(edges.items())
            if package_of(b) == "cli" and not any(a == c or a.startswith(c + ".") for c in CLI_IMPORTERS)]


def test_only_the_cli_and_the_demo_import_the_cli(graph):
    bad = _cli_imports(graph)
    assert not bad, "library code imports the CLI: " + "; ".join(bad)


def test_a_planted_cycle_is_found_and_named():
    # the proof that the checks bite: function-level imports that close graspnet.labels_io ->
    # labelling.rect_labels -> graspnet (a module and a package cycle) and reach the CLI from train
    planted = {
        "gsj.graspnet.labels_io": (GSJ / "graspnet" / "labels_io.py").read_text()
        + "\n\ndef _planted():\n    from gsj.labelling import rect_labels  # noqa: F401\n",
        "gsj.train.parallel": (GSJ / "train" / "parallel.py").read_text()
        + "\n\ndef _planted():\n    from gsj.cli import main  # noqa: F401\n",
    }
    g = import_graph(extra=planted)
    module = _module_cycle_message(g)
    assert module is not None and "gsj.graspnet.labels_io -> gsj.labelling.rect_labels" in module, module
    package = _package_cycle_message(g)
    assert package is not None and "graspnet" in package and "labelling" in package, package
    assert _cli_imports(g) == ["gsj.train.parallel -> gsj.cli (line %d)" % g["gsj.train.parallel"]["gsj.cli"]]

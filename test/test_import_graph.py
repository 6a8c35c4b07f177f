"""The import graph of the four packages: no cycle, and the layers import one way.

Layers, bottom up: ``biped_sim`` (the physics library), ``biped_vision`` and
``biped_control`` (control may use vision, never the reverse), ``vla_biped`` (the
application shell: ROS runtime, nodes, analysis, CLI, benchmarks).  Inside the shell,
``vla_biped.ros`` is below ``vla_biped.nodes``, which is below the rest.

Every ``import`` is read with :mod:`ast` from the sources (nothing is imported), at module
level and inside functions alike: a function-local import runs later, but it is still a
dependency, and one that would close a cycle hides a tangle the layering forbids.
"""

from __future__ import annotations

import ast
from pathlib import Path
from typing import Dict, List, Optional, Set, Tuple

import pytest

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("biped_sim", "biped_control", "biped_vision", "vla_biped")

#: (importer prefix, forbidden imported prefixes)
FORBIDDEN = (
    ("biped_sim", ("biped_control", "biped_vision", "vla_biped")),
    ("biped_vision", ("biped_control", "vla_biped")),
    ("biped_control", ("vla_biped",)),
    ("vla_biped.ros", ("vla_biped.nodes", "vla_biped.analysis", "vla_biped.cli", "vla_biped.cli_nodes",
                       "vla_biped.cli_walk", "vla_biped.commands", "vla_biped.bench")),
    ("vla_biped.nodes", ("vla_biped.analysis", "vla_biped.cli", "vla_biped.cli_nodes", "vla_biped.cli_walk",
                         "vla_biped.commands", "vla_biped.bench")),
)


def module_files(root: Path = REPO) -> Dict[str, Path]:
    """Module name -> source file, for every module of the packages under ``root``."""
    out = {}
    for pkg in PACKAGES:
        if not (root / pkg).is_dir():
            continue
        for f in sorted((root / pkg).rglob("*.py")):
            parts = list(f.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = f
    return out


def _resolve(name: str, modules: Set[str]) -> Optional[str]:
    """The most specific module of ours that ``name`` (a dotted import target) names."""
    while name:
        if name in modules:
            return name
        name = name.rpartition(".")[0]
    return None


def imports_of(module: str, path: Path, modules: Set[str]) -> List[Tuple[str, bool]]:
    """(imported module of ours, function-local?) for every import statement of a module."""
    tree = ast.parse(path.read_text(), filename=str(path))
    is_pkg = path.name == "__init__.py"
    out: List[Tuple[str, bool]] = []

    def visit(node, local: bool):
        for child in ast.iter_child_nodes(node):
            inner = local or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.Import):
                for a in child.names:
                    m = _resolve(a.name, modules)
                    if m:
                        out.append((m, local))
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = module.split(".") if is_pkg else module.split(".")[:-1]
                    base = base[:len(base) - (child.level - 1)]
                    target = ".".join(base + ([child.module] if child.module else []))
                else:
                    target = child.module
                for a in child.names:
                    # ``from pkg import submodule`` imports the submodule
                    m = _resolve(f"{target}.{a.name}", modules) or _resolve(target, modules)
                    if m:
                        out.append((m, local))
            visit(child, inner)

    visit(tree, False)
    return [(m, loc) for m, loc in out if m != module]


def import_graph(root: Path = REPO, *, local: bool = True) -> Dict[str, Set[str]]:
    """module -> the modules of ours it imports (with function-local imports if ``local``)."""
    files = module_files(root)
    names = set(files)
    return {m: {t for t, loc in imports_of(m, f, names) if local or not loc} for m, f in files.items()}


def find_cycle(graph: Dict[str, Set[str]]) -> Optional[List[str]]:
    """A cycle [a, b, ..., a] of the directed graph, or None (iterative depth-first search)."""
    WHITE, GREY, BLACK = 0, 1, 2
    colour = {n: WHITE for n in graph}
    for start in sorted(graph):
        if colour[start] != WHITE:
            continue
        stack = [(start, iter(sorted(graph.get(start, ()))))]
        path = [start]
        colour[start] = GREY
        while stack:
            node, it = stack[-1]
            nxt = next(it, None)
            if nxt is None:
                colour[node] = BLACK
                stack.pop()
                path.pop()
                continue
            c = colour.setdefault(nxt, WHITE)
            if c == GREY:
                return path[path.index(nxt):] + [nxt]
            if c == WHITE:
                colour[nxt] = GREY
                stack.append((nxt, iter(sorted(graph.get(nxt, ())))))
                path.append(nxt)
    return None


def _under(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


def layer_violations(graph: Dict[str, Set[str]]) -> List[Tuple[str, str]]:
    out = []
    for m, targets in sorted(graph.items()):
        for low, banned in FORBIDDEN:
            if _under(m, low):
                out += [(m, t) for t in sorted(targets) if any(_under(t, b) for b in banned)]
    return out


# --------------------------------------------------------------------------- the finder


def test_cycle_finder_finds_a_cycle_and_only_a_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) in (
        ["a", "b", "c", "a"], ["b", "c", "a", "b"], ["c", "a", "b", "c"])
    assert find_cycle({"a": {"a"}}) == ["a", "a"]
    # a diamond is not a cycle
    assert find_cycle({"a": {"b", "c"}, "b": {"d"}, "c": {"d"}, "d": set()}) is None
    assert find_cycle({"a": {"b"}, "b": set(), "c": {"b"}}) is None


def test_the_import_reader_sees_relative_local_and_from_package_imports(tmp_path):
    pkg = tmp_path / "biped_sim"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from . import b\n\ndef f():\n    from .sub import c\n")
    (pkg / "b.py").write_text("import biped_sim.a\n")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "c.py").write_text("from ..b import x\n")
    g = import_graph(tmp_path)
    assert g["biped_sim.a"] == {"biped_sim.b", "biped_sim.sub.c"}
    assert g["biped_sim.sub.c"] == {"biped_sim.b"}
    assert import_graph(tmp_path, local=False)["biped_sim.a"] == {"biped_sim.b"}
    assert find_cycle(g) in (["biped_sim.a", "biped_sim.b", "biped_sim.a"],
                             ["biped_sim.b", "biped_sim.a", "biped_sim.b"])
    assert layer_violations({"biped_sim.a": {"vla_biped.cli"}}) == [("biped_sim.a", "vla_biped.cli")]


# --------------------------------------------------------------------------- the packages


@pytest.fixture(scope="module")
def graph():
    g = import_graph()
    assert {"biped_sim.plant", "biped_control.loop", "vla_biped.cli", "vla_biped.nodes.plant_node"} <= set(g)
    return g


def test_no_import_cycle(graph):
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_no_import_cycle_at_module_level():
    cycle = find_cycle(import_graph(local=False))
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_layers_import_one_way(graph):
    bad = layer_violations(graph)
    assert not bad, "imports against the layering: " + "; ".join(f"{a} -> {b}" for a, b in bad)

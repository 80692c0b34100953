"""The package-level import graph has no cycle, counting every import of every module.

Nodes are the first-level parts of ``ethiplan``: its subpackages (``spec``,
``ltl``, ``automata``, ...) and top-level modules (``cli``, ``errors``,
``graphs``, ...), plus the package's own ``__init__``. An edge ``a -> b`` is any
import in a module of ``a`` of something in ``b``: at module level, inside a
function, under ``if TYPE_CHECKING``, absolute (``import ethiplan.b``,
``from ethiplan.b import x``, ``from ethiplan import b``) or relative. An import
inside a function hides a cycle from Python, not from a reader: it is counted.
"""

from __future__ import annotations

import ast
from collections import deque
from pathlib import Path

import ethiplan
from ethiplan.graphs import strongly_connected_components

PACKAGE = Path(ethiplan.__file__).resolve().parent
ROOT_NODE = "ethiplan/__init__"

Edge = tuple[str, str]


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def node_of(module: str) -> str | None:
    """The first-level part a dotted module name belongs to (None outside the package)."""
    parts = module.split(".")
    if parts[0] != "ethiplan":
        return None
    return parts[1] if len(parts) > 1 else ROOT_NODE


def is_part(name: str) -> bool:
    return (PACKAGE / name).is_dir() or (PACKAGE / f"{name}.py").is_file()


def imported_modules(path: Path, tree: ast.AST):
    """(dotted target, line) for every import in the module, nested ones included."""
    here = module_name(path)
    package = here if path.name == "__init__.py" else here.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target == "ethiplan":
                # ``from ethiplan import x``: x may be a part of its own.
                for alias in node.names:
                    yield (f"ethiplan.{alias.name}" if is_part(alias.name) else "ethiplan"), node.lineno
            else:
                yield target, node.lineno


def import_graph() -> dict[Edge, list[str]]:
    """Every edge between two different parts, with the ``file:line`` of each import making it."""
    edges: dict[Edge, list[str]] = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        source = node_of(module_name(path))
        tree = ast.parse(path.read_text(), filename=str(path))
        for target, line in imported_modules(path, tree):
            dest = node_of(target)
            if dest is None or dest == source:
                continue
            where = f"{path.relative_to(PACKAGE.parent)}:{line}"
            edges.setdefault((source, dest), []).append(where)
    return edges


def a_cycle(component: set[str], edges: dict[Edge, list[str]]) -> list[str]:
    """A shortest cycle through the component's first node (by name), as a list of nodes."""
    start = min(component)
    succ = {v: sorted(b for (a, b) in edges if a == v and b in component) for v in component}
    parent: dict[str, str] = {}
    queue = deque([start])
    while queue:
        v = queue.popleft()
        for w in succ[v]:
            if w == start:
                path = [v]
                while path[-1] != start:
                    path.append(parent[path[-1]])
                return [*reversed(path), start]
            if w not in parent:
                parent[w] = v
                queue.append(w)
    raise AssertionError(f"{component} is not strongly connected")


def describe(component: list[str], edges: dict[Edge, list[str]]) -> str:
    cycle = a_cycle(set(component), edges)
    lines = [f"{' -> '.join(cycle)}  (parts in this cycle group: {', '.join(sorted(component))})"]
    for a, b in zip(cycle, cycle[1:]):
        where = edges[(a, b)]
        more = f" (and {len(where) - 3} more)" if len(where) > 3 else ""
        lines.append(f"    {a} -> {b}: {', '.join(where[:3])}{more}")
    return "\n".join(lines)


def test_the_graph_sees_every_kind_of_import() -> None:
    """The walker itself: a nested, a relative and a ``from ethiplan import x`` import are found."""
    tree = ast.parse(
        "import ethiplan.ltl.parse\n"
        "from ethiplan import errors, __version__\n"
        "def f():\n    from ..verify import analyse\n    from . import network\n"
    )
    found = set(imported_modules(PACKAGE / "agent" / "train.py", tree))
    assert found == {("ethiplan.ltl.parse", 1), ("ethiplan.errors", 2), ("ethiplan", 2),
                     ("ethiplan.verify", 4), ("ethiplan.agent", 5)}
    assert [node_of(m) for m, _ in sorted(found)] == [ROOT_NODE, "agent", "errors", "ltl", "verify"]


def test_package_import_graph_has_no_cycle() -> None:
    edges = import_graph()
    nodes = sorted({v for edge in edges for v in edge})
    succ = {v: sorted(b for (a, b) in edges if a == v) for v in nodes}
    groups = [sorted(c) for c in strongly_connected_components(nodes, succ.__getitem__) if len(c) > 1]
    assert not groups, "the package's parts import each other in a cycle:\n" + "\n".join(
        describe(c, edges) for c in sorted(groups))


BENCHMARK_ONLY = ("stable_baselines3", "sb3_contrib")
"""The peers extra: only ``ethiplan/bench/peers.py`` may import these."""


def test_only_the_peers_benchmark_imports_sb3() -> None:
    allowed = PACKAGE / "bench" / "peers.py"
    offenders = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if path == allowed:
            continue
        tree = ast.parse(path.read_text(), filename=str(path))
        offenders += [f"{path.relative_to(PACKAGE.parent)}:{line} imports {target}"
                      for target, line in imported_modules(path, tree) if target.split(".")[0] in BENCHMARK_ONLY]
    assert not offenders, offenders


def test_normal_paths_load_no_sb3() -> None:
    import subprocess
    import sys

    code = ("import sys, ethiplan.cli, ethiplan.pipeline, ethiplan.bench.__main__, ethiplan.bench.train\n"
            f"print(sorted(m for m in sys.modules if m.split('.')[0] in {BENCHMARK_ONLY!r}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=PACKAGE.parent)
    assert out.stdout.strip() == "[]"


def test_import_ethiplan_loads_neither_torch_nor_gymnasium() -> None:
    import subprocess
    import sys

    code = ("import sys, ethiplan\n"
            "assert callable(ethiplan.train_env) and callable(ethiplan.load_env_policy)\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'gymnasium')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=PACKAGE.parent)
    assert out.stdout.strip() == "[]"

"""The import graph of src/eetg_jax (read from the source, nothing imported): commands only
call down, and no two modules import each other (the backend choice and what both backends
share live below both, in episode.py)."""

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"


def _module(path: Path) -> str:
    parts = path.relative_to(SRC).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _graph() -> dict[str, set[str]]:
    """module -> the eetg_jax modules it imports anywhere (top level or inside functions)."""
    mods = {_module(p): p for p in SRC.rglob("*.py")}
    graph = {}
    for name, path in mods.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                deps |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                deps.add(node.module)
                deps |= {f"{node.module}.{a.name}" for a in node.names}
        graph[name] = {d for d in deps if d in mods and d != name}
    return graph


def test_only_the_entry_point_imports_the_commands():
    up = {
        (m, d)
        for m, deps in _graph().items()
        for d in deps
        if d.startswith("eetg_jax.cli") and not m.startswith("eetg_jax.cli")
    }
    assert up == {("eetg_jax.__main__", "eetg_jax.cli")}


def test_no_import_circles():
    graph = _graph()
    circles = set()

    def visit(node, path):
        for d in graph[node]:
            if d in path:
                circles.add(frozenset(path[path.index(d) :]))
            elif len(path) < 12:
                visit(d, path + [d])

    for m in graph:
        visit(m, [m])
    # a package importing its own modules (eetg_jax/qd/__init__.py) is no circle
    circles = {
        c
        for c in circles
        if not any(a != b and b.startswith(a + ".") for a in c for b in c) or len(c) > 2
    }
    assert not circles, sorted(map(sorted, circles))

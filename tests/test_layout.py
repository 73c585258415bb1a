"""The package layout, read from the source: dependencies point one way and no package imports itself
in a circle.

scenes <- sim, landmarks, slam (independent of each other) <- trunkslam. Every import counts, at module
level or inside a function, since an import deferred into a function is still a dependency.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("scenes", "sim", "landmarks", "slam", "trunkslam")

# package -> the project packages it may import (besides itself)
ALLOWED = {
    "scenes": set(),
    "sim": {"scenes"},
    "landmarks": {"scenes"},
    "slam": {"scenes"},
    "trunkslam": {"scenes", "sim", "landmarks", "slam"},
}


def _module_name(path: Path, root: Path = ROOT) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path, root: Path = ROOT) -> set[str]:
    """Absolute names of every module imported by the file at ``path`` (relative imports resolved)."""
    name = _module_name(path, root)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            # ``from pkg import sub`` depends on the submodule pkg.sub when there is one, on pkg otherwise
            for alias in node.names:
                sub = f"{module}.{alias.name}"
                found.add(sub if (root / Path(*sub.split("."))).with_suffix(".py").exists()
                          or (root / Path(*sub.split(".")) / "__init__.py").exists() else module)
    return found


def _sources(root: Path = ROOT) -> dict[str, Path]:
    return {_module_name(p, root): p for pkg in PACKAGES for p in sorted((root / pkg).rglob("*.py"))}


def _graph(root: Path = ROOT) -> dict[str, set[str]]:
    """module -> project modules it imports (only names that are modules of the project)."""
    modules = _sources(root)
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        graph[name] = {m for m in _imports(path, root) if m in modules and m != name}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


@pytest.mark.parametrize("package", PACKAGES)
def test_package_imports_only_what_it_may(package):
    bad = []
    for name, path in _sources().items():
        if name.split(".")[0] != package:
            continue
        for module in _imports(path):
            top = module.split(".")[0]
            if top in PACKAGES and top != package and top not in ALLOWED[package]:
                bad.append(f"{path.relative_to(ROOT)} imports {module}")
    assert not bad, f"{package} may import only {sorted(ALLOWED[package]) or 'no project package'}:\n" + "\n".join(bad)


@pytest.mark.parametrize("package", PACKAGES)
def test_no_import_circle_inside_a_package(package):
    graph = _graph()
    inside = {m: {w for w in deps if w.split(".")[0] == package} for m, deps in graph.items()
              if m.split(".")[0] == package}
    # the package's own __init__ re-exports its modules; a module that imports the package back closes a
    # circle through it, so the __init__ stays in the graph
    circles = _cycles(inside)
    assert not circles, f"import circles inside {package}: " + "; ".join(" <-> ".join(c) for c in circles)


def test_the_checker_sees_a_circle_and_a_forbidden_import(tmp_path):
    """The two checks above on a made-up tree: a circle _a -> _b -> _a and slam importing sim."""
    files = {"slam/__init__.py": "", "slam/_a.py": "from slam._b import f\n",
             "slam/_b.py": "def f():\n    from . import _a\n    import sim\n", "sim/__init__.py": ""}
    for pkg in PACKAGES:
        (tmp_path / pkg).mkdir()
    for fname, text in files.items():
        (tmp_path / fname).write_text(text)
    graph = _graph(tmp_path)
    circles = _cycles({m: {w for w in d if w.startswith("slam")} for m, d in graph.items() if m.startswith("slam")})
    assert circles == [["slam._a", "slam._b"]], f"expected one circle slam._a <-> slam._b, got {circles}"
    assert "sim" in _imports(tmp_path / "slam" / "_b.py", tmp_path), _imports(tmp_path / "slam" / "_b.py", tmp_path)

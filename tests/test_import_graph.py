"""The import graph of ``uav_subsume_env`` and ``train``, read from the source with
``ast`` (nothing is imported): no circles, no arrow that runs the wrong way.

Every ``import`` statement counts, at module level or inside a function (a lazy
import is still an arrow); imports of packages outside the project do not. An
arrow goes to the module named: ``from a.b import c`` goes to ``a.b.c`` when that is
a module, else to ``a.b``. Importing ``a.b.c`` also runs ``a/__init__.py`` and
``a/b/__init__.py``; those implied arrows to parent packages are not counted, or
every package would be a circle with its ``__init__``.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("uav_subsume_env", "train")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _sources() -> dict[str, Path]:
    """Module name -> source file, for every module of the two packages."""
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            out[_module_name(path)] = path
    return out


MODULES = _sources()


def _internal(name: str) -> bool:
    return name.split(".")[0] in PACKAGES


def _resolve(name: str) -> str:
    """The deepest module of the project that ``name`` names (``a.b.func`` ->
    ``a.b``)."""
    while name not in MODULES and "." in name:
        name = name.rsplit(".", 1)[0]
    return name


def _imports(module: str, path: Path) -> list[tuple[str, int]]:
    """(absolute name imported, line) of every import statement of ``path``,
    relative imports resolved, project or not."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.extend((alias.name, node.lineno) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                if node.module:
                    base.append(node.module)
                source = ".".join(base)
            else:
                source = node.module or ""
            for alias in node.names:
                sub = f"{source}.{alias.name}"
                out.append((sub if sub in MODULES else source, node.lineno))
    return out


def _edges() -> dict[str, dict[str, int]]:
    """module -> {imported project module: first line}, self-imports left out."""
    graph: dict[str, dict[str, int]] = {m: {} for m in MODULES}
    for module, path in MODULES.items():
        for name, line in _imports(module, path):
            if not _internal(name):
                continue
            target = _resolve(name)
            if target in MODULES and target != module:
                graph[module].setdefault(target, line)
    return graph


GRAPH = _edges()


def _where(a: str, b: str) -> str:
    path = MODULES[a].relative_to(ROOT)
    return f"{a} -> {b} ({path}:{GRAPH[a][b]})"


def _components(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    comps: list[list[str]] = []

    def strong(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    return comps


def _cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """One circle through each strongly connected component of more than one
    module, as the list of its modules, first repeated at the end."""
    out = []
    for comp in _components(graph):
        members = set(comp)
        start = comp[0]
        # breadth first from start back to start, inside the component
        prev: dict[str, str] = {}
        frontier = [start]
        found = None
        while frontier and found is None:
            nxt = []
            for v in frontier:
                for w in sorted(graph[v]):
                    if w not in members:
                        continue
                    if w == start:
                        found = v
                        break
                    if w not in prev:
                        prev[w] = v
                        nxt.append(w)
                if found is not None:
                    break
            frontier = nxt
        path = [start]
        v = found
        while v != start:
            path.append(v)
            v = prev[v]
        path.append(start)
        out.append(path[:1] + path[1:-1][::-1] + path[-1:])
    return out


def test_graph_is_read():
    """The walk sees the modules and arrows it is meant to check."""
    assert "uav_subsume_env.envs.parallel" in MODULES
    assert "train.cli" in MODULES
    assert "uav_subsume_env.envs.scenario" in GRAPH["uav_subsume_env.envs.parallel"]
    assert "train.config" in GRAPH["train.cli"]


def test_cycle_finder_finds_a_planted_circle():
    graph = {"a": {"b": 1}, "b": {"c": 1}, "c": {"a": 1, "d": 1}, "d": {}}
    assert _cycles(graph) == [["a", "b", "c", "a"]]
    assert _cycles({"a": {"b": 1}, "b": {}}) == []


def test_no_import_cycles():
    bad = []
    for comp, cyc in zip(_components(GRAPH), _cycles(GRAPH)):
        arrows = [_where(a, b) for a, b in zip(cyc, cyc[1:])]
        bad.append(
            f"modules importing each other: {', '.join(comp)}\n"
            f"  one circle: {' -> '.join(cyc)}\n    " + "\n    ".join(arrows)
        )
    assert not bad, "import circles:\n" + "\n".join(bad)


def _library_imports() -> list[tuple[str, Path, str, int]]:
    """(module, file, absolute name, line) of every import under uav_subsume_env/."""
    out = []
    for module, path in MODULES.items():
        if module.split(".")[0] == "uav_subsume_env":
            out.extend((module, path, n, line) for n, line in _imports(module, path))
    return out


def _rel(path: Path) -> str:
    return str(path.relative_to(ROOT))


def test_library_does_not_import_train():
    bad = [
        f"{m} imports {n} ({_rel(p)}:{line})"
        for m, p, n, line in _library_imports()
        if n == "train" or n.startswith("train.")
    ]
    assert not bad, "uav_subsume_env/ imports train/:\n" + "\n".join(bad)


def test_library_does_not_touch_sys_path():
    bad = []
    for module, path in MODULES.items():
        if module.split(".")[0] != "uav_subsume_env":
            continue
        for i, text in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if "sys.path" in text:
                bad.append(f"{_rel(path)}:{i}: {text.strip()}")
    assert not bad, "uav_subsume_env/ mentions sys.path:\n" + "\n".join(bad)


def test_library_does_not_import_its_own_init():
    """No module of the library imports the package's ``__init__``
    (``import uav_subsume_env``, ``from uav_subsume_env import parallel_env``):
    it imports the module that owns what it needs."""
    bad = [
        f"{m} imports {n} ({_rel(p)}:{line})"
        for m, p, n, line in _library_imports()
        if n == "uav_subsume_env" and m != "uav_subsume_env"
    ]
    assert not bad, "imports of the package __init__:\n" + "\n".join(bad)


def test_envs_do_not_import_policies():
    """The env layer is below the policies: no arrow from ``uav_subsume_env.envs``
    to the evaluation package or the agents (the baseline policy)."""
    upward = ("uav_subsume_env.evaluation", "uav_subsume_env.agents")
    bad = [
        f"{m} imports {n} ({_rel(p)}:{line})"
        for m, p, n, line in _library_imports()
        if m.startswith("uav_subsume_env.envs")
        and any(n == u or n.startswith(u + ".") for u in upward)
    ]
    assert not bad, "envs import policies:\n" + "\n".join(bad)

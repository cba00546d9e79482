"""The layout's rules, checked on the source: data flows one way (fmus ← fmubuild, fmus ← orchestrate),
no import circle among the host's modules, and no private name imported across modules."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("fmus", "fmubuild", "orchestrate")


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = path
    return out


def _imports(path: Path, module: str, top_level_only: bool) -> list[tuple[str, list[str]]]:
    """(imported module, names) for every import in ``path`` (module level only, when asked)."""
    tree = ast.parse(path.read_text())
    nodes = tree.body if top_level_only else list(ast.walk(tree))
    found = []
    pkg = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in nodes:
        if isinstance(node, ast.Import):
            found += [(a.name, []) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(pkg.split(".")[: len(pkg.split(".")) - node.level + 1] + ([base] if base else []))
            found.append((base, [a.name for a in node.names]))
    return found


def test_fmus_imports_nothing_of_the_host_or_the_build():
    for name, path in _modules().items():
        if name.split(".")[0] == "fmus":
            for target, _ in _imports(path, name, top_level_only=False):
                assert target.split(".")[0] not in ("orchestrate", "fmubuild"), (name, target)


def test_no_import_circle_among_module_level_imports():
    mods = _modules()
    graph = {m: set() for m in mods}
    for name, path in mods.items():
        for target, names in _imports(path, name, top_level_only=True):
            for cand in [target] + [f"{target}.{n}" for n in names]:
                if cand in mods and cand != name:
                    graph[name].add(cand)
    # a package's __init__ importing its own submodules is how packages re-export; not a circle
    for name in graph:
        graph[name] = {t for t in graph[name] if not (t.startswith(name + ".") and mods[name].name == "__init__.py")}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in graph[node]:
            if state.get(nxt) == 1:
                raise AssertionError("import circle: " + " -> ".join(stack[stack.index(nxt):] + [nxt]))
            if nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node)


def test_no_private_name_is_imported_across_modules():
    mods = _modules()
    offenders = []
    for name, path in mods.items():
        for target, names in _imports(path, name, top_level_only=False):
            if target.split(".")[0] in PACKAGES:
                offenders += [f"{name}: from {target} import {n}" for n in names
                              if n.startswith("_") and not (n.startswith("__") and n.endswith("__"))]
    assert not offenders, offenders

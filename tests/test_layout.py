"""The layout's rules, checked on the source: data flows one way (fmus ← fmubuild, fmus ← orchestrate),
no import circle among the project's modules (counting imports inside functions too), and no private
name used across modules (imported, read as a module's attribute, or read on another module's object)."""
from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("fmus", "fmubuild", "orchestrate", "tools", "benchmarks")

#: underscore names that are documented public API of the standard library: namedtuple's methods and
#: fields, and ``os._exit`` (the exit that skips cleanup handlers, for a child process)
PUBLIC_UNDERSCORE = frozenset({"_replace", "_asdict", "_fields", "_field_defaults", "_make", "_exit"})


@cache
def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = path
    return out


@cache
def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(), filename=str(path))


def _package(module: str) -> str:
    """The package a module's relative imports start from."""
    return module if _modules()[module].name == "__init__.py" else module.rpartition(".")[0]


def _resolve(node: ast.ImportFrom, module: str) -> str:
    if not node.level:
        return node.module or ""
    parts = _package(module).split(".")
    base = parts[: len(parts) - node.level + 1]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(module: str) -> list[tuple[str, list[str]]]:
    """(imported module, names) for every import statement in ``module``, at any depth (functions too)."""
    found = []
    for node in ast.walk(_tree(_modules()[module])):
        if isinstance(node, ast.Import):
            found += [(a.name, []) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            found.append((_resolve(node, module), [a.name for a in node.names]))
    return found


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _within(module: str, owner: str) -> bool:
    """Whether ``module`` lies inside the package that holds ``owner`` (where ``owner``'s privates live)."""
    pkg = owner.rpartition(".")[0]
    return module == owner or (bool(pkg) and module.startswith(pkg + "."))


def import_graph() -> dict[str, set[str]]:
    """module -> the project modules it imports. ``from p import m`` depends on the submodule ``p.m`` when
    there is one (the package ``p`` is then already initialized or initializing), else on ``p``; the
    implicit import of a module's parent packages is not an edge (every submodule would be one)."""
    mods = _modules()
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for name in mods:
        for target, names in _imports(name):
            subs = [f"{target}.{n}" for n in names if f"{target}.{n}" in mods]
            if len(subs) < len(names) or not names:
                subs.append(target)
            graph[name] |= {t for t in subs if t in mods and t != name}
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import circles: every set of modules that reach each other (Tarjan's strongly connected
    components with more than one module), each sorted, in sorted order."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        for nxt in sorted(graph[node]):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            group = []
            while not group or group[-1] != node:
                group.append(stack.pop())
            if len(group) > 1:
                out.append(sorted(group))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return sorted(out)


def _module_aliases(module: str) -> dict[str, str]:
    """Local name -> module, for every name this module binds to a module (``import a.b as c``,
    ``import a.b`` binding ``a``, ``from a import b`` where ``a.b`` is a project module)."""
    aliases = {}
    for node in ast.walk(_tree(_modules()[module])):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.asname:
                    aliases[a.asname] = a.name
                else:
                    aliases[a.name.split(".")[0]] = a.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(node, module)
            for a in node.names:
                if f"{base}.{a.name}" in _modules():
                    aliases[a.asname or a.name] = f"{base}.{a.name}"
    return aliases


def _dotted(node: ast.expr) -> str | None:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute) and (head := _dotted(node.value)):
        return f"{head}.{node.attr}"
    return None


@cache
def _defined(module: str) -> tuple[set[str], set[str]]:
    """Private names ``module`` defines (its functions, classes, methods, the names it assigns, class
    attributes among them, and the attributes it assigns on ``self`` or ``cls``), and the private
    attributes it assigns on other objects."""
    own, tagged = set(), set()
    for node in ast.walk(_tree(_modules()[module])):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            own.add(node.name)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            own.add(node.id)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
            (own if _dotted(node.value) in ("self", "cls") else tagged).add(node.attr)
        elif isinstance(node, ast.Call) and _dotted(node.func) in ("setattr", "object.__setattr__") \
                and len(node.args) > 1 and isinstance(node.args[1], ast.Constant):
            own.add(node.args[1].value)
    return {n for n in own if isinstance(n, str) and _private(n)}, {n for n in tagged if _private(n)}


@cache
def _own_names(module: str) -> frozenset[str]:
    """The private attribute names that are ``module``'s own: those it defines, and those it sets on
    other objects (a mark on an exception it raises) when no other module defines them. Using these on
    an object is within the module."""
    own, tagged = _defined(module)
    elsewhere = set().union(*(_defined(m)[0] for m in _modules() if m != module))
    return frozenset(own | (tagged - elsewhere))


def private_uses(module: str) -> list[str]:
    """Every private name ``module`` uses from another module."""
    mods = _modules()
    out = []
    for target, names in _imports(module):
        parts = target.split(".")
        for i, part in enumerate(parts):
            owner = ".".join(parts[: i + 1])
            if _private(part) and not _within(module, owner):
                out.append(f"imports the private module {owner}")
        for n in names:
            if _private(n) and not (f"{target}.{n}" in mods and _within(module, f"{target}.{n}")):
                out.append(f"from {target} import {n}")
    aliases = _module_aliases(module)
    own = _own_names(module)
    for node in ast.walk(_tree(mods[module])):
        if not (isinstance(node, ast.Attribute) and _private(node.attr)) or node.attr in PUBLIC_UNDERSCORE:
            continue
        head = _dotted(node.value)
        root = head.split(".")[0] if head else None
        if root in aliases:  # an attribute of a module: the module path is the owner
            owner = aliases[root] + head[len(root):]
            if not _within(module, f"{owner}.{node.attr}"):
                out.append(f"line {node.lineno}: {head}.{node.attr} (a module's private name)")
        elif head in ("self", "cls", "super()"):
            continue
        elif node.attr not in own:
            out.append(f"line {node.lineno}: {ast.unparse(node)} (another module's private attribute)")
    return sorted(out, key=lambda use: int(use.split()[1].rstrip(":")) if use.startswith("line ") else -1)


def test_fmus_imports_nothing_of_the_host_or_the_build():
    for name in _modules():
        if name.split(".")[0] == "fmus":
            for target, _ in _imports(name):
                assert target.split(".")[0] not in ("orchestrate", "fmubuild", "tools", "benchmarks"), \
                    (name, target)


def test_no_import_circle_counting_imports_inside_functions():
    found = circles(import_graph())
    assert not found, "import circles: " + "; ".join(" <-> ".join(c) for c in found)


def test_no_private_name_is_used_across_modules():
    offenders = [f"{name}: {use}" for name in _modules() for use in private_uses(name)]
    assert not offenders, "\n".join(offenders)


# the checks themselves, on small sources: what they must catch and what they must let through

def _check_source(tmp_path, monkeypatch, files: dict[str, str]):
    for rel, text in files.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    monkeypatch.setattr(__import__(__name__), "ROOT", tmp_path)
    monkeypatch.setattr(__import__(__name__), "PACKAGES", ("pkg",))
    for cached in (_modules, _tree, _defined, _own_names):
        cached.cache_clear()
    try:
        return circles(import_graph()), {m: private_uses(m) for m in _modules()}
    finally:
        for cached in (_modules, _tree, _defined, _own_names):
            cached.cache_clear()


def test_the_checks_see_a_circle_through_a_function_level_import(tmp_path, monkeypatch):
    circle, _ = _check_source(tmp_path, monkeypatch, {
        "pkg/__init__.py": "",
        "pkg/a.py": "from pkg.b import g\n",
        "pkg/b.py": "def g():\n    from pkg import a\n    return a\n",
    })
    assert circle == [["pkg.a", "pkg.b"]]


def test_the_checks_see_a_submodule_importing_its_package_init(tmp_path, monkeypatch):
    circle, _ = _check_source(tmp_path, monkeypatch, {
        "pkg/__init__.py": "from pkg.laws import LAWS\n",
        "pkg/laws/__init__.py": "from pkg.laws import pid\nclass Law: ...\nLAWS = {'pid': pid.Pid}\n",
        "pkg/laws/pid.py": "from pkg.laws import Law\nclass Pid(Law): ...\n",
    })
    assert circle == [["pkg.laws", "pkg.laws.pid"]]


def test_the_checks_let_a_package_re_export_its_submodules(tmp_path, monkeypatch):
    circle, uses = _check_source(tmp_path, monkeypatch, {
        "pkg/__init__.py": "",
        "pkg/laws/__init__.py": "from pkg.laws import base, pid\nfrom pkg.laws.base import Law\n",
        "pkg/laws/base.py": "class Law:\n    def __init__(self):\n        self._pend = None\n",
        "pkg/laws/pid.py": "from pkg.laws import _common\nfrom pkg.laws.base import Law\n"
                           "class Pid(Law):\n    def f(self, other):\n        return self._pend, other._pend\n",
        "pkg/laws/_common.py": "",
    })
    assert circle == []
    assert uses["pkg.laws.pid"] == ["line 5: other._pend (another module's private attribute)"]


def test_the_checks_see_private_names_of_modules_and_objects(tmp_path, monkeypatch):
    _, uses = _check_source(tmp_path, monkeypatch, {
        "pkg/__init__.py": "",
        "pkg/core.py": "class Core:\n    def __init__(self):\n        self._sample = 0\n"
                       "def _helper():\n    pass\n",
        "pkg/slave.py": "import sys\nimport pkg.core as c\nfrom pkg.core import _helper\n"
                        "from lib._internal import f\n"
                        "def g(core):\n    core._sample = 1\n    sys._getframe(1)\n"
                        "    return c._helper, core._sample\n"
                        "def h(err):\n    err._reported = True\n    return err._reported\n",
    })
    assert uses["pkg.core"] == []
    assert uses["pkg.slave"] == [
        "from pkg.core import _helper",
        "imports the private module lib._internal",
        "line 6: core._sample (another module's private attribute)",
        "line 7: sys._getframe (a module's private name)",
        "line 8: c._helper (a module's private name)",
        "line 8: core._sample (another module's private attribute)",
    ]

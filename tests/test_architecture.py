"""The import rule of the layout (docs/architecture.md), checked on every module's parsed imports.

* ``motion`` and ``protocol`` import nothing else of the project; ``model`` imports ``motion``; ``viewer``
  imports ``protocol`` and ``motion``; ``runtime`` imports ``protocol``, ``motion`` and ``model``; only the
  top-level ``morphostyle`` modules (``cli``, ``demo``) join ``runtime`` and ``viewer``. The leaf modules
  ``morphostyle.errors``, ``morphostyle.canonical`` and ``morphostyle.paths`` may be imported by all and import
  nothing of the project.
* No import cycles between modules (imports inside functions count too).
* No private name (``_x``) imported from, or read off, another module of the project.

Every import is counted, at module level or inside a function. The checker runs on a tree it is given, so
the tests below also show that it catches a deliberately wrong import, a cycle and a private name.
"""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FOLDERS = {"motion": "motion", "protocol": "protocol", "model": "model", "runtime": "runtime", "viewer": "viewer",
           "morphostyle": ""}  # folder -> package under morphostyle ("" = the top-level package itself)
LEAVES = {"morphostyle.errors", "morphostyle.canonical", "morphostyle.paths"}
ALLOWED = {  # package -> packages it may import (besides itself and the leaves)
    "motion": set(),
    "protocol": set(),
    "model": {"motion"},
    "viewer": {"protocol", "motion"},
    "runtime": {"protocol", "motion", "model"},
    "top": {"motion", "protocol", "model", "runtime", "viewer"},
}


def module_files(root: Path) -> dict[str, Path]:
    """Dotted module name -> file, for every .py of the package folders under ``root``."""
    out: dict[str, Path] = {}
    for folder, pkg in FOLDERS.items():
        base = root / folder
        if not base.is_dir():
            continue
        for path in sorted(base.rglob("*.py")):
            rel = path.relative_to(base).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            out[".".join(["morphostyle", *([pkg] if pkg else []), *parts])] = path
    return out


def package_of(module: str) -> str:
    if module in LEAVES:
        return "leaf"
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in ALLOWED else "top"


def imports_of(path: Path, module: str, known: set[str]) -> tuple[set[str], list[str]]:
    """(project modules imported, private names used across modules) of one file."""
    tree = ast.parse(path.read_text(), str(path))
    found: set[str] = set()
    private: list[str] = []
    aliases: dict[str, str] = {}  # local name -> imported project module

    def resolve(name: str) -> str | None:
        while name and name not in known:
            name = name.rpartition(".")[0]
        return name or None

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                target = resolve(a.name)
                if target:
                    found.add(target)
                    if a.asname:
                        aliases[a.asname] = target
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            base = node.module
            if not base.startswith("morphostyle"):
                continue
            for a in node.names:
                full = f"{base}.{a.name}"
                if full in known:  # from package import module
                    found.add(full)
                    aliases[a.asname or a.name] = full
                else:
                    target = resolve(base)
                    if target:
                        found.add(target)
                        if a.name.startswith("_") and not a.name.startswith("__") and target != module:
                            private.append(f"{module} imports {target}.{a.name}")
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases
                and node.attr.startswith("_") and not node.attr.startswith("__")
                and aliases[node.value.id] != module):
            private.append(f"{module} uses {aliases[node.value.id]}.{node.attr}")
    found.discard(module)
    return found, private


def check(root: Path) -> list[str]:
    """Every violation of the rule under ``root``, as readable lines (empty = the layout holds)."""
    files = module_files(root)
    known = set(files)
    graph: dict[str, set[str]] = {}
    problems: list[str] = []
    for module, path in files.items():
        deps, private = imports_of(path, module, known)
        # a package's __init__ and its parent packages are implied by importing a submodule: not edges
        deps = {d for d in deps if not module.startswith(d + ".")}
        graph[module] = deps
        problems += private
        src = package_of(module)
        for d in sorted(deps):
            dst = package_of(d)
            if dst == "leaf" or dst == src:
                continue
            if src == "leaf" or dst == "top" or dst not in ALLOWED[src]:
                problems.append(f"{module} ({src}) must not import {d} ({dst})")
    problems += [f"import cycle: {' -> '.join(c)}" for c in cycles(graph)]
    return problems


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One representative cycle per strongly connected component of more than one module (Tarjan)."""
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
            if w not in graph:
                continue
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
                out.append(sorted(comp) + [sorted(comp)[0]])

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_repository_follows_the_import_rule() -> None:
    problems = check(REPO)
    assert not problems, "\n".join(problems)


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return tmp_path


def test_a_wrong_import_is_caught(tmp_path: Path) -> None:
    root = _tree(tmp_path, {
        "motion/skeleton.py": "from morphostyle.model.config import X\n",
        "model/config.py": "X = 1\n",
        "viewer/app.py": "def f():\n    from morphostyle.runtime import worker\n",
        "runtime/worker.py": "from morphostyle.motion import skeleton\nfrom morphostyle.errors import DataError\n",
        "morphostyle/errors.py": "",
    })
    problems = check(root)
    assert "morphostyle.motion.skeleton (motion) must not import morphostyle.model.config (model)" in problems
    assert "morphostyle.viewer.app (viewer) must not import morphostyle.runtime.worker (runtime)" in problems
    assert len(problems) == 2  # runtime -> motion and anything -> errors are allowed


def test_a_cycle_and_a_private_name_are_caught(tmp_path: Path) -> None:
    root = _tree(tmp_path, {
        "model/a.py": "from morphostyle.model import b\n",
        "model/b.py": "from morphostyle.model.a import _hidden\n",
        "runtime/c.py": "from morphostyle.model import a\nY = a._secret\n",
    })
    problems = check(root)
    assert "import cycle: morphostyle.model.a -> morphostyle.model.b -> morphostyle.model.a" in problems
    assert "morphostyle.model.b imports morphostyle.model.a._hidden" in problems
    assert "morphostyle.runtime.c uses morphostyle.model.a._secret" in problems

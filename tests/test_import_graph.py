"""The package's import graph keeps its layers (issue 31, docs/design.md): no import circles and
no arrow that runs back up.

The graph is read from the source with ``ast`` (nothing is imported): every ``import`` and
``from ... import`` of ``haco_jax`` in a module counts, module-level or inside a function (a lazy
import is an arrow all the same). ``from haco_jax.pkg import name`` is an arrow to
``haco_jax.pkg.name`` where that is a module, else to ``haco_jax.pkg``.
"""

from __future__ import annotations

import ast
import os
from functools import lru_cache

import pytest

ROOT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "haco_jax")


@lru_cache(maxsize=None)
def modules() -> dict[str, str]:
    """``{dotted module name: file path}`` of every module of ``haco_jax`` (a package is its
    ``__init__.py``)."""
    found = {}
    for folder, _, files in os.walk(ROOT):
        for name in files:
            if name.endswith(".py"):
                path = os.path.join(folder, name)
                dotted = os.path.relpath(path, os.path.dirname(ROOT))[:-3].replace(os.sep, ".")
                found[dotted.removesuffix(".__init__")] = path
    return found


def _owner(name: str) -> str | None:
    """The module that ``name`` (a dotted import target) lives in."""
    mods = modules()
    while name and name not in mods:
        name = name.rpartition(".")[0]
    return name or None


@lru_cache(maxsize=None)
def graph() -> dict[str, frozenset[str]]:
    """``{module: the haco_jax modules it imports}`` (self-imports left out)."""
    edges = {}
    for module, path in modules().items():
        with open(path, encoding="utf-8") as f:
            tree = ast.parse(f.read(), path)
        package = module if path.endswith("__init__.py") else module.rpartition(".")[0]
        targets = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                targets.update(_owner(a.name) for a in node.names if a.name.split(".")[0] == "haco_jax")
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:  # relative: from .x import y
                    parts = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    base = ".".join(parts + ([base] if base else []))
                if base.split(".")[0] != "haco_jax":
                    continue
                for a in node.names:
                    full = f"{base}.{a.name}"
                    targets.add(full if full in modules() else _owner(base))
        targets.discard(None)
        targets.discard(module)
        edges[module] = frozenset(targets)
    return edges


def cycles() -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    edges, index, low, stack, on_stack, found = graph(), {}, {}, [], set(), []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges[v]):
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
                found.append(sorted(component))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return found


def inside(module: str, *parts: str) -> bool:
    """``module`` is one of ``haco_jax.<part>`` or below it."""
    return any(module == f"haco_jax.{p}" or module.startswith(f"haco_jax.{p}.") for p in parts)


#: (name, the modules a rule is about, the modules they must not import); the numbers are the
#: rules of docs/design.md's layout section.
CORE = ("layers", "networks", "losses", "train_state", "learners")
RULES = [
    ("1: nothing below cli/ imports it", lambda m: not inside(m, "cli"), lambda t: inside(t, "cli")),
    ("2: config/ imports nothing of the package", lambda m: inside(m, "config"), lambda t: not inside(t, "config")),
    (
        "3: the learners' core knows batches, not the loop, the disk, the env or the human",
        lambda m: inside(m, *CORE),
        lambda t: inside(t, "training", "runs", "loop", "cli", "envs", "human", "sweep"),
    ),
    (
        "4a: envs/ imports no human, learner or training",
        lambda m: inside(m, "envs"),
        lambda t: inside(t, "human", "learners", "training", "loop"),
    ),  # fmt: skip
    (
        "4b: human/ imports no learner, training or loop",
        lambda m: inside(m, "human"),
        lambda t: inside(t, "learners", "training", "loop"),
    ),  # fmt: skip
    (
        "5: evaluation/ takes a policy: no learner, training or run folder",
        lambda m: inside(m, "evaluation"),
        lambda t: inside(t, "learners", "training", "runs", "loop"),
    ),  # fmt: skip
    (
        "6a: training/ and runs/ never import the loop",
        lambda m: inside(m, "training", "runs"),
        lambda t: inside(t, "loop"),
    ),  # fmt: skip
    ("6b: runs/ never imports training/", lambda m: inside(m, "runs"), lambda t: inside(t, "training")),
]


def test_graph_reads_the_package():
    assert "haco_jax.loop" in graph() and "haco_jax.buffer" in graph()["haco_jax.loop"] | {"haco_jax.buffer"}
    assert sum(len(v) for v in graph().values()) > 50  # the walk finds the arrows


def test_no_import_cycles():
    assert cycles() == []


@pytest.mark.parametrize("rule", RULES, ids=[r[0] for r in RULES])
def test_layer_rule(rule):
    _, applies, forbidden = rule
    broken = sorted(f"{m} -> {t}" for m, targets in graph().items() if applies(m) for t in targets if forbidden(t))
    assert broken == []


def test_only_package_faces_reexport():
    """Rule 8: outside ``__init__.py`` no import of the package is kept unused (``noqa: F401``, a
    re-export). An optional dependency's availability probe (``import ray  # noqa: F401``) is none."""
    offenders = []
    for module, path in modules().items():
        if path.endswith("__init__.py"):
            continue
        with open(path, encoding="utf-8") as f:
            offenders += [f"{module}:{i}" for i, line in enumerate(f, 1) if "noqa: F401" in line and "haco_jax" in line]
    assert offenders == []


#: Issue 31's size bar: files stay readable in one sitting, classes stay one job.
MAX_MODULE_LINES, MAX_CLASS_LINES = 300, 200


def test_no_module_or_class_over_the_size_bar():
    """No module of the package over :data:`MAX_MODULE_LINES` lines, no class (``class`` line to
    its last line) over :data:`MAX_CLASS_LINES`."""
    too_long = []
    for module, path in modules().items():
        with open(path, encoding="utf-8") as f:
            source = f.read()
        if source.count("\n") > MAX_MODULE_LINES:
            too_long.append(f"{module}: {source.count(chr(10))} lines")
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, ast.ClassDef) and node.end_lineno - node.lineno + 1 > MAX_CLASS_LINES:
                too_long.append(f"{module}.{node.name}: {node.end_lineno - node.lineno + 1} lines")
    assert too_long == []

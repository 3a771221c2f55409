"""The rules of docs/ARCHITECTURE.md, read from the source: which package may import which (every
import counts, those inside functions too), no import cycle between modules, one module that
changes a job's or a run's state, and the sizes of classes and functions."""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("cli", "orchestrator", "workers", "db", "minsub_core")

MAY_IMPORT = {
    "cli": {"orchestrator", "db", "workers", "minsub_core"},
    "orchestrator": {"workers", "db", "minsub_core"},
    "workers": {"minsub_core"},
    "db": {"minsub_core"},
    "minsub_core": set(),
}
"""docs/ARCHITECTURE.md, "Packages and what each may import"."""

LARGEST_CLASS = 250
"""lines, in `orchestrator/` and `db/`"""
LARGEST_FUNCTION = 60
"""lines of a function's body (its signature and docstring left out), outside migrations"""


def _modules(*folders: str) -> Iterator[tuple[str, Path]]:
    for folder in folders:
        for path in sorted((ROOT / folder).rglob("*.py")):
            if "migrations" in path.parts:
                continue
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            yield name, path


def _imports(path: Path) -> Iterator[tuple[int, str]]:
    """Every module `path` imports, wherever the import is (a function, `TYPE_CHECKING`)."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.lineno, node.module
            for alias in node.names:  # `from db import repository` imports `db.repository`
                yield node.lineno, f"{node.module}.{alias.name}"


MODULES = dict(_modules(*PACKAGES))


def _project_imports(path: Path) -> set[str]:
    return {m for _, m in _imports(path) if m in MODULES}


def test_each_package_imports_only_what_the_table_allows() -> None:
    wrong = []
    for name, path in MODULES.items():
        package = name.partition(".")[0]
        for line, module in _imports(path):
            other = module.partition(".")[0]
            if other in PACKAGES and other != package and other not in MAY_IMPORT[package]:
                wrong.append(f"{path.relative_to(ROOT)}:{line} imports {module}")
            if other in ("tests", "bench"):
                wrong.append(f"{path.relative_to(ROOT)}:{line} imports {module}")
    assert not wrong, wrong


def test_the_benchmarks_import_nothing_of_the_tests() -> None:
    wrong = [
        f"{path.relative_to(ROOT)}:{line}"
        for _, path in _modules("bench")
        for line, module in _imports(path)
        if module.partition(".")[0] == "tests"
    ]
    assert not wrong, wrong


def _defined(path: Path) -> set[str]:
    """The names a module defines or imports at its top level."""
    names: set[str] = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, ast.Assign):
            names.update(t.id for t in node.targets if isinstance(t, ast.Name))
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.add(node.target.id)
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names.update((a.asname or a.name).split(".")[0] for a in node.names)
    return names


def test_the_benchmarks_import_what_exists() -> None:
    """bench/ runs in no test: every name it imports from the project must still exist (a
    rename broke `bench/synthetic.py` once)."""
    missing = []
    for _, path in _modules("bench"):
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.ImportFrom) or node.level or not node.module:
                continue
            if node.module.partition(".")[0] not in PACKAGES:
                continue
            where = f"{path.relative_to(ROOT)}:{node.lineno}"
            if node.module not in MODULES:
                missing.append(f"{where} {node.module}")
                continue
            defined = _defined(MODULES[node.module])
            missing += [
                f"{where} {node.module}.{a.name}"
                for a in node.names
                if a.name not in defined and f"{node.module}.{a.name}" not in MODULES
            ]
    assert not missing, missing


def test_no_module_imports_itself_through_others() -> None:
    """No cycle of imports between the project's modules, those inside functions included."""
    graph = {name: _project_imports(path) - {name} for name, path in MODULES.items()}
    # A package's `__init__` imports its own modules; importing `db.x` runs `db/__init__` first,
    # which is no edge back to `db.x`.
    graph = {n: {m for m in deps if not n.startswith(f"{m}.")} for n, deps in graph.items()}
    cycles = []
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(name: str, path: list[str]) -> None:
        state[name] = 1
        for dep in sorted(graph[name]):
            if state.get(dep) == 1:
                cycles.append(" -> ".join([*path[path.index(dep) :], dep]))
            elif dep not in state:
                visit(dep, [*path, dep])
        state[name] = 2

    for name in sorted(graph):
        if name not in state:
            visit(name, [name])
    assert not cycles, cycles
    assert "orchestrator.jobs" in graph["orchestrator.coordinator"]  # the graph has the edges


def test_the_pure_decisions_load_no_database_nor_learner() -> None:
    """`orchestrator.decisions` and `orchestrator.held_out` reach no SQLAlchemy, torch, SB3 or
    Ray through any import (docs/ARCHITECTURE.md); gymnasium only where the config names an
    env's default features (`resolved_features`)."""
    heavy = ("sqlalchemy", "torch", "stable_baselines3", "ray")
    seen, todo = set(), ["orchestrator.decisions", "orchestrator.held_out"]
    reached = set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        for _, module in _imports(MODULES[name]):
            if module in MODULES:
                todo.append(module)
            elif module.partition(".")[0] in heavy:
                reached.add(f"{name} imports {module}")
    assert not reached, sorted(reached)


def _state_writes(path: Path) -> Iterator[str]:
    """`x.state = ...` (alone or in a tuple) and `Job(...)` rows, with their line."""
    for node in ast.walk(ast.parse(path.read_text())):
        targets: list[ast.expr] = []
        if isinstance(node, ast.Assign):
            targets = list(node.targets)
        elif isinstance(node, (ast.AugAssign, ast.AnnAssign)):
            targets = [node.target]
        for target in targets:
            for leaf in target.elts if isinstance(target, ast.Tuple) else [target]:
                if isinstance(leaf, ast.Attribute) and leaf.attr == "state":
                    yield f"{path.relative_to(ROOT)}:{node.lineno} sets .state"
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "Job":
            yield f"{path.relative_to(ROOT)}:{node.lineno} makes a Job row"


def test_only_the_lifecycle_contract_changes_a_state() -> None:
    """Every change of a job's, a run's or an iteration's state goes through `db.lifecycle`,
    which checks it against the legal transitions."""
    writes = [
        write
        for name, path in MODULES.items()
        if name != "db.lifecycle"
        for write in _state_writes(path)
    ]
    assert not writes, writes
    assert list(_state_writes(MODULES["db.lifecycle"]))  # the check finds what it looks for


def _size(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    body = node.body
    if len(body) > 1 and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
        body = body[1:]
    return (node.end_lineno or node.lineno) - body[0].lineno + 1


def _definitions(*folders: str) -> Iterator[tuple[str, ast.AST]]:
    for _, path in _modules(*folders):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
                yield f"{path.relative_to(ROOT)}:{node.lineno} {node.name}", node


@pytest.mark.parametrize("folder", ["orchestrator", "db"])
def test_no_class_of_the_coordinator_or_the_storage_is_large(folder: str) -> None:
    large = {
        where: (node.end_lineno or 0) - node.lineno + 1
        for where, node in _definitions(folder)
        if isinstance(node, ast.ClassDef)
    }
    assert max(large.values()) <= LARGEST_CLASS, sorted(large.items(), key=lambda kv: -kv[1])[:3]


def test_no_function_is_large() -> None:
    large = {
        where: _size(node)
        for where, node in _definitions(*PACKAGES, "results")
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
        and _size(node) > LARGEST_FUNCTION
    }
    assert not large, large

"""Every identifier the docs cite in backticks exists: a module, a function, a class, its method
or attribute, a table's column (docs drift otherwise: `finished_job(..., other_than)` outlived the
function by a release). Read from the source with `ast`, nothing imported."""

from __future__ import annotations

import ast
import builtins
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("cli", "orchestrator", "workers", "db", "minsub_core", "results")
DOCS = [*sorted((ROOT / "docs").glob("*.md")), ROOT / "README.md"]
FILE_SUFFIXES = {"py", "md", "toml", "csv", "json", "png", "db", "txt", "yaml", "gif", "log"}
CITED = re.compile(r"`([A-Za-z_]\w*(?:\.[A-Za-z_]\w*)+)(?:\([^`]*\))?`")
"""`a.b` or `a.b(...)`: a dotted name, called or not"""
CALLED = re.compile(r"`([A-Za-z_]\w*)\([^`]*\)`")
"""`f(...)`: a plain name, called"""
OUTSIDE = {"f", "ceil", "exp", "EnumClass", "RunConfig", "predict", "make_vec_env"}
OUTSIDE |= {"importorskip", "json_extract"}
"""plain names the docs call that are math or other libraries' (SB3, Ray, pytest, SQLite)"""


def _members(node: ast.ClassDef) -> set[str]:
    found = set()
    for n in ast.walk(node):
        if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)):
            found.add(n.name)
        elif isinstance(n, ast.AnnAssign) and isinstance(n.target, ast.Name):
            found.add(n.target.id)
        elif isinstance(n, ast.Assign):
            found.update(t.id for t in n.targets if isinstance(t, ast.Name))
        elif isinstance(n, ast.Attribute) and isinstance(n.ctx, ast.Store):
            found.add(n.attr)  # self.x = ...
    return found


def _top_level(tree: ast.Module) -> dict[str, set[str] | None]:
    """A module's names; a class maps to its members."""
    names: dict[str, set[str] | None] = {}
    for node in tree.body:
        if isinstance(node, ast.ClassDef):
            names[node.name] = _members(node)
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            names[node.name] = None
        elif isinstance(node, ast.Assign):
            names.update((t.id, None) for t in node.targets if isinstance(t, ast.Name))
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names[node.target.id] = None
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names.update(((a.asname or a.name).split(".")[0], None) for a in node.names)
    return names


def _modules() -> dict[str, dict[str, set[str] | None]]:
    found = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            if "migrations" in path.parts:
                continue
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            found[name] = _top_level(ast.parse(path.read_text()))
    return found


MODULES = _modules()
BY_LAST = {}
for _name in MODULES:
    BY_LAST.setdefault(_name.rsplit(".", 1)[-1], []).append(_name)
CLASSES: dict[str, list[set[str]]] = {}
for _names in MODULES.values():
    for _key, _value in _names.items():
        if _value is not None:
            CLASSES.setdefault(_key, []).append(_value)


def _table_name(node: ast.ClassDef) -> str | None:
    for n in node.body:
        if isinstance(n, ast.Assign) and getattr(n.targets[0], "id", "") == "__tablename__":
            value = n.value
            return value.value if isinstance(value, ast.Constant) else None
    return None


TABLES = {
    name: _members(node)
    for node in ast.parse((ROOT / "db" / "models.py").read_text()).body
    if isinstance(node, ast.ClassDef) and (name := _table_name(node)) is not None
}


def _in_module(module: str, rest: list[str]) -> bool:
    names = MODULES[module]
    if not rest or rest == ["__file__"]:
        return True
    if rest[0] not in names:
        return len(rest) == 1 and f"{module}.{rest[0]}" in MODULES
    members = names[rest[0]]
    return len(rest) == 1 or (members is not None and len(rest) == 2 and rest[1] in members)


def exists(cited: str) -> bool | None:
    """Whether a cited dotted name exists; None when it names nothing of the project (a file,
    another library's API)."""
    parts = cited.split(".")
    if parts[-1] in FILE_SUFFIXES:
        return None
    if parts[0] in TABLES and len(parts) == 2 and parts[1] in TABLES[parts[0]]:
        return True
    for i in range(len(parts), 0, -1):
        prefix = ".".join(parts[:i])
        modules = [prefix] if prefix in MODULES else BY_LAST.get(prefix, []) if i == 1 else []
        if modules:
            return any(_in_module(m, parts[i:]) for m in modules)
    if parts[0] in CLASSES:
        return len(parts) == 2 and any(parts[1] in members for members in CLASSES[parts[0]])
    if parts[0] in TABLES:
        return False
    return None


def test_the_checker_tells_a_missing_name_from_one_that_exists() -> None:
    assert exists("orchestrator.jobs.JobRunner.run")
    assert exists("lifecycle.settle_job") and exists("JobRunner.run")
    assert exists("jobs.training_key") and exists("runs.result")
    assert exists("repository.finished_job") is False
    assert exists("JobRunner.no_such_method") is False
    assert exists("jobs.no_such_column") is False
    assert exists("np.linalg.norm") is None and exists("docs/ALGORITHM.md") is None


def test_every_identifier_the_docs_cite_exists() -> None:
    known = set(dir(builtins)) | OUTSIDE
    for names in MODULES.values():
        known.update(names)
        known.update(*(members for members in names.values() if members))
    missing = []
    for doc in DOCS:
        for line, text in enumerate(doc.read_text().splitlines(), start=1):
            missing += [
                f"{doc.relative_to(ROOT)}:{line} {cited}"
                for cited in CITED.findall(text)
                if exists(cited) is False
            ]
            missing += [
                f"{doc.relative_to(ROOT)}:{line} {called}()"
                for called in CALLED.findall(text)
                if called not in known
            ]
    assert not missing, missing


def test_the_architecture_and_the_interfaces_describe_public_contracts() -> None:
    """ARCHITECTURE.md and INTERFACES.md name no private function, method or attribute (`_x`,
    `Class._x`): they describe what callers may rely on, which a refactoring keeps."""
    private = re.compile(r"`(?:[A-Za-z]\w*\.)*_[a-z]\w*(?:\([^`]*\))?`")
    named = [
        f"{name}:{line} {hit}"
        for name in ("ARCHITECTURE.md", "INTERFACES.md")
        for line, text in enumerate((ROOT / "docs" / name).read_text().splitlines(), start=1)
        for hit in private.findall(text)
    ]
    assert not named, named


def test_the_modules_the_docs_list_exist() -> None:
    """The modules INTERFACES.md lists (a bullet `- `name``) and ARCHITECTURE.md's module tables
    (`name.py` in the first column) exist: a bare module name has no dot for the check above
    (`results` and `reports` outlived their renaming to `held_out` and `summaries`)."""
    bullet = re.compile(r"^- `([A-Za-z_][\w.]*)`")
    cell = re.compile(r"`([A-Za-z_]\w*)\.py`")
    listed = [
        ("INTERFACES.md", line, name)
        for line, text in enumerate((ROOT / "docs" / "INTERFACES.md").read_text().splitlines(), 1)
        if (m := bullet.match(text)) and (name := m.group(1))
    ]
    listed += [
        ("ARCHITECTURE.md", line, name)
        for line, text in enumerate((ROOT / "docs" / "ARCHITECTURE.md").read_text().splitlines(), 1)
        if text.startswith("| `")
        for name in cell.findall(text.split("|")[1])
    ]
    assert len(listed) > 30  # both lists were read
    missing = [f"{doc}:{line} {name}" for doc, line, name in listed if not _is_module(name)]
    assert not missing, missing


def _is_module(name: str) -> bool:
    return name in MODULES or bool(BY_LAST.get(name))

"""The dependency lock: `constraints.txt`, the exact version of every package the install takes.

The README's install commands pass it to pip (``-c constraints.txt``), so a fresh machine gets the
versions CI tested, whatever was released since. One file covers the default install and every
extra (``dev``, ``mujoco``, ...): pip installs only what the requested extras need, each at its
pinned version. It is made for CPython 3.11 on x86-64 Linux, with the CPU build of torch.

    python scripts/lock.py            # refresh: resolve pyproject.toml anew, write the lock
    python scripts/lock.py --check --extras dev
        # CI: the lock satisfies pyproject.toml, and every package the project (with those
        # extras) needs is installed at its locked version; other packages (a system Python's
        # own) are not the project's and are ignored

Refreshing asks pip to resolve the project with all its extras from scratch (``pip install
--dry-run --ignore-installed --report``: nothing is installed), so it takes each package's newest
version that pyproject.toml allows. Run the tests on the new lock before committing it.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import tomllib
from importlib import metadata
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
LOCK = ROOT / "constraints.txt"
PROJECT = "minsub-orch"
TORCH = "torch==2.13.0"
"""The CPU build (a plain resolution of torch takes a multi-GB CUDA build)."""
SEEDED = {"pip", "setuptools", "wheel"}
"""What a virtual environment comes with: not the project's to pin."""
HEADER = """\
# The dependency lock (scripts/lock.py): every package that `pip install -e '.[all extras]'`
# takes, at the version the tests passed with. CPython 3.11, x86-64 Linux, torch's CPU build.
# Refresh: python scripts/lock.py   Check: python scripts/lock.py --check
"""


def pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def requirements() -> list[tuple[str, Requirement]]:
    """Every requirement of pyproject.toml: (where it stands, the requirement)."""
    project = pyproject()["project"]
    found = [("dependencies", Requirement(r)) for r in project["dependencies"]]
    for extra, reqs in project.get("optional-dependencies", {}).items():
        found += [(f"[{extra}]", Requirement(r)) for r in reqs]
    return found


def read_lock(path: Path = LOCK) -> dict[str, Version]:
    """The lock's pins: canonical name -> version."""
    pins = {}
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, _, version = line.partition("==")
            pins[canonicalize_name(name)] = Version(version)
    return pins


def resolve() -> dict[str, str]:
    """What pip resolves for the project with all its extras, from scratch: name -> version."""
    extras = ",".join(pyproject()["project"].get("optional-dependencies", {}))
    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "report.json"
        subprocess.run(
            [
                sys.executable,
                "-m",
                "pip",
                "install",
                "--quiet",
                "--dry-run",
                "--ignore-installed",
                "--report",
                str(report),
                TORCH,
                f"{ROOT}[{extras}]",
            ],
            check=True,
        )
        installed = json.loads(report.read_text())["install"]
    found = {}
    for item in installed:
        name = item["metadata"]["name"]
        if canonicalize_name(name) not in {PROJECT, *SEEDED}:
            # The local label (+cpu) is the build's, not a version pip can be asked for.
            found[name] = str(Version(item["metadata"]["version"]).public)
    return found


def write_lock(pins: dict[str, str], path: Path = LOCK) -> None:
    lines = [f"{name}=={pins[name]}" for name in sorted(pins, key=canonicalize_name)]
    path.write_text(HEADER + "\n".join(lines) + "\n")


def installed_closure(extras: set[str]) -> tuple[dict[str, Version], list[str]]:
    """The installed packages the project needs with ``extras``, transitively: name -> version.

    Walks the installed distributions' own requirements from the project down, evaluating
    markers for this interpreter and for the extras each package was asked for. Packages outside
    this closure (a system Python's own, say) are not the project's and are not looked at.
    Returns the closure and the required packages that are not installed.
    """
    found: dict[str, Version] = {}
    missing: list[str] = []
    asked: dict[str, set[str]] = {}
    todo: list[tuple[str, set[str]]] = [(PROJECT, set(extras))]
    while todo:
        name, wanted = todo.pop()
        key = canonicalize_name(name)
        if key in asked and wanted <= asked[key]:
            continue
        asked[key] = asked.get(key, set()) | wanted
        try:
            dist = metadata.distribution(key)
        except metadata.PackageNotFoundError:
            missing.append(name)
            continue
        if key not in {PROJECT, *SEEDED}:
            found[key] = Version(dist.version)
        for line in dist.requires or []:
            req = Requirement(line)
            if req.marker is None or any(
                req.marker.evaluate({"extra": extra}) for extra in {"", *asked[key]}
            ):
                todo.append((req.name, set(req.extras)))
    return found, missing


def problems(pins: dict[str, Version], extras: set[str]) -> list[str]:
    """What is wrong with the lock against pyproject.toml and this environment's install."""
    found = []
    for where, req in requirements():
        pinned = pins.get(canonicalize_name(req.name))
        if pinned is None:
            found.append(f"{req.name} ({where} in pyproject.toml) is not in the lock")
        elif not req.specifier.contains(pinned, prereleases=True):
            found.append(f"{req.name}=={pinned} in the lock does not satisfy {req} ({where})")
    closure, missing = installed_closure(extras)
    found += [f"{name} is required but not installed" for name in sorted(missing)]
    for name, installed in sorted(closure.items()):
        if name not in pins:
            found.append(f"{name} {installed} is installed but not in the lock")
        elif Version(installed.public) != pins[name]:
            found.append(f"{name} {installed} is installed, the lock has {pins[name]}")
    return found


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="check instead of refreshing")
    parser.add_argument(
        "--extras", default="", help="with --check: the extras installed, comma-separated (dev,...)"
    )
    args = parser.parse_args()
    if not args.check:
        write_lock(resolve())
        print(f"wrote {LOCK.relative_to(ROOT)}; run the tests on it before committing")
        return 0
    extras = {canonicalize_name(e) for e in args.extras.split(",") if e}
    unknown = extras - {
        canonicalize_name(e) for e in pyproject()["project"].get("optional-dependencies", {})
    }
    if unknown:
        parser.error(f"no such extra in pyproject.toml: {', '.join(sorted(unknown))}")
    found = problems(read_lock(), extras)
    for line in found:
        print(f"lock: {line}", file=sys.stderr)
    if found:
        print("lock: refresh it with `python scripts/lock.py`", file=sys.stderr)
        return 1
    closure, _ = installed_closure(extras)
    print(
        f"lock: {LOCK.name} matches pyproject.toml, and the {len(closure)} packages the"
        f" project needs here are at their locked versions"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())

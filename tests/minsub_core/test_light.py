"""The core tests run without the heavy stack (issue 14, item 9).

`minsub_core` is pure numpy, and so are its tests: they must run, and pass, on a machine where
torch, Ray, SB3, gymnasium and SQLAlchemy are not installed. This runs them in a subprocess in
which importing any of those fails as if it were not installed, and records every attempt, so
that an import swallowed by a ``try`` or an ``importorskip`` is caught too.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

HEAVY = ("torch", "ray", "stable_baselines3", "gymnasium", "sqlalchemy")
ROOT = Path(__file__).resolve().parents[2]
CORE_TESTS = Path(__file__).resolve().parent

# Imported by `site` at start-up from the first `sitecustomize` on sys.path (PYTHONPATH comes
# before site-packages). Each blocked attempt is appended to the file named in MINSUB_BLOCK_LOG.
SITECUSTOMIZE = f"""\
import os
import sys

BLOCKED = {HEAVY!r}


class BlockHeavy:
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in BLOCKED:
            with open(os.environ["MINSUB_BLOCK_LOG"], "a") as log:
                log.write(name + "\\n")
            raise ModuleNotFoundError(f"No module named {{name!r}} (blocked by test_light)")
        return None


sys.meta_path.insert(0, BlockHeavy())
"""


def _run(args: list[str], blocker: Path, log: Path) -> subprocess.CompletedProcess[str]:
    path = os.pathsep.join(p for p in (str(blocker), os.environ.get("PYTHONPATH")) if p)
    env = os.environ | {
        "PYTHONPATH": path,
        "MINSUB_BLOCK_LOG": str(log),
        "HYPOTHESIS_STORAGE_DIRECTORY": str(log.parent / "hypothesis"),
    }
    return subprocess.run(
        [sys.executable, *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300
    )


@pytest.mark.slow  # the core tests again, in a subprocess
def test_core_tests_pass_without_the_heavy_stack(tmp_path: Path) -> None:
    blocker = tmp_path / "blocker"
    blocker.mkdir()
    (blocker / "sitecustomize.py").write_text(SITECUSTOMIZE)
    log = tmp_path / "blocked.log"

    # The blocker is really loaded: every heavy package is unimportable under it.
    for name in HEAVY:
        probe = _run(["-c", f"import {name}"], blocker, log)
        assert probe.returncode != 0, name
        assert "blocked by test_light" in probe.stderr, probe.stderr
    assert log.read_text().split() == list(HEAVY)
    log.unlink()

    done = _run(
        [
            "-m",
            "pytest",
            str(CORE_TESTS),
            f"--ignore={Path(__file__).resolve()}",  # not this test again
            "-q",
            "-p",
            "no:cacheprovider",
            "-n",
            "0",  # one process: the project's addopts ask for two
        ],
        blocker,
        log,
    )
    out = done.stdout + done.stderr
    assert done.returncode == 0, out
    # The summary is stdout's last line; stderr may end with a warning from a pytest plugin the
    # machine has besides the project's (CI's Python has pytest-benchmark, which warns under xdist).
    summary = done.stdout.strip().splitlines()[-1]
    assert " passed" in summary, out
    assert "skipped" not in summary, out  # every core test runs, none skips for a missing module
    assert not log.exists(), f"heavy imports attempted: {log.read_text().split()}"

"""Shared fixtures: a working directory and a database per test, one Ray cluster per test
process (each of pytest-xdist's two).

This module is loaded by every test, the numpy-only `tests/minsub_core` included, so it imports
nothing heavy: `tests.support` (which pulls in SQLAlchemy, Ray and SB3 through the orchestrator)
is imported inside the fixtures that need it. `tests/minsub_core/test_light.py` checks this.
"""

from __future__ import annotations

import os
import secrets
import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest

# The numeric pin (workers.numerics) before any test loads torch, as `minsub-orch` does.
import workers  # noqa: F401

# Ray 2.61 requires a token on every cluster, and a `ray start` finds none on a fresh machine
# (a bare `ray.init()` makes ~/.ray/auth_token; `ray start` does not). One token for the session,
# in the environment that every process the tests start inherits (pytest-xdist's workers too:
# the controller loads this module first), so that the suite neither needs nor writes
# ~/.ray/auth_token. tests/test_docker.py's head makes its own, as the compose head does.
os.environ.setdefault("RAY_AUTH_TOKEN", secrets.token_hex(32))

LONG_POLES = ("tests/test_readme.py", "tests/test_readme_configuration.py")
"""The files of the suite's longest work: the README's commands, in two halves (together 3 to 6
minutes on 2 cores), one for each process to start with."""


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Longest work first, so that shorter tests fill in around it: the README's two files, then
    the files with slow tests, then the rest, each file's tests in their
    own order. pytest-xdist hands out whole files in this order (`--dist loadfile` with
    `--no-loadscope-reorder`, the project's addopts); its default order, the files with the most
    tests first, left the walkthrough to the end, alone on one worker while the other idled."""
    files: dict[str, list[pytest.Item]] = {}
    for item in items:
        files.setdefault(item.nodeid.split("::", 1)[0], []).append(item)

    def rank(name: str) -> int:
        if name in LONG_POLES:
            return 0
        return 1 if any(item.get_closest_marker("slow") for item in files[name]) else 2

    items[:] = [item for name in sorted(files, key=rank) for item in files[name]]


@pytest.fixture(autouse=True)
def _cwd_in_tmp_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Run every test in its own `tmp_path`, so that whatever writes to the working directory
    (MuJoCo's MUJOCO_LOG.TXT, a relative storage root or database path) lands there and not in
    the checkout. Tests find the repository's files from `__file__`, never from the cwd."""
    monkeypatch.chdir(tmp_path)


@pytest.fixture
def db_url(tmp_path: Path) -> str:
    return f"sqlite:///{tmp_path / 'minsub.db'}"


@pytest.fixture(scope="session")
def ray_cluster() -> Iterator[str]:
    """The test process's one Ray cluster (`ray start --head`, 2 CPUs, one node), started by the
    first test that needs it: every test of the process that runs on Ray shares it."""
    from tests.support import RayNode, free_port, short_temp_dir

    port = free_port()
    temp = short_temp_dir()
    head = RayNode(
        [
            "--head",
            f"--port={port}",
            "--num-cpus=2",
            "--node-ip-address=127.0.0.1",
            "--include-dashboard=false",
            f"--temp-dir={temp}",
        ],
        ready_port=port,
    )
    try:
        yield f"127.0.0.1:{port}"
    finally:
        head.kill()
        shutil.rmtree(temp, ignore_errors=True)

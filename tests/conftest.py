"""Shared fixtures: an in-process dispatcher, a database per test, a Ray cluster per module."""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.support import InlineDispatcher, RayNode, free_port, short_temp_dir


@pytest.fixture
def inline_dispatcher() -> InlineDispatcher:
    return InlineDispatcher()


@pytest.fixture
def db_url(tmp_path: Path) -> str:
    return f"sqlite:///{tmp_path / 'minsub.db'}"


@pytest.fixture(scope="module")
def ray_cluster() -> Iterator[str]:
    """A one-node Ray cluster (`ray start --head`, 2 CPUs) shared by a test module."""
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

"""Shared fixtures: an in-process dispatcher, a database per test, a Ray cluster per module."""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from tests.support import InlineDispatcher, free_port


@pytest.fixture
def inline_dispatcher() -> InlineDispatcher:
    return InlineDispatcher()


@pytest.fixture
def db_url(tmp_path: Path) -> str:
    return f"sqlite:///{tmp_path / 'minsub.db'}"


@pytest.fixture(scope="module")
def ray_cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A one-node Ray cluster (`ray start --head`, 2 CPUs) shared by a test module."""
    ray_bin = shutil.which("ray")
    assert ray_bin, "the ray CLI is installed with ray[tune]"
    port = free_port()
    temp = tmp_path_factory.mktemp("ray")
    env = os.environ | {"RAY_USAGE_STATS_ENABLED": "0"}
    subprocess.run(
        [
            ray_bin,
            "start",
            "--head",
            f"--port={port}",
            "--num-cpus=2",
            "--include-dashboard=false",
            f"--temp-dir={temp}",
            "--disable-usage-stats",
        ],
        check=True,
        env=env,
        capture_output=True,
    )
    address = f"127.0.0.1:{port}"
    try:
        time.sleep(1)
        yield address
    finally:
        subprocess.run([ray_bin, "stop", "--force"], env=env, capture_output=True)

"""Fixtures of the modules that kill, fail or interrupt a real `minsub-orch` run and compare it
with an uninterrupted one (`test_resume.py`, `test_faults.py`): the run they all make is
the `run_to_break` fixture, two iterations of the tiny config."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from orchestrator.config import ExperimentConfig, config_to_toml
from tests.support import tiny_config, uninterrupted_state


@pytest.fixture(scope="module")
def run_to_break() -> ExperimentConfig:
    """The config those modules' runs are launched with."""
    return tiny_config(iterations=2)


@pytest.fixture(scope="module")
def config_file(tmp_path_factory: pytest.TempPathFactory, run_to_break: ExperimentConfig) -> Path:
    """`run_to_break` as a TOML file, for `minsub-orch launch --config`."""
    path = tmp_path_factory.mktemp("config") / "tiny.toml"
    path.write_text(config_to_toml(run_to_break, preset="smoke"))
    return path


@pytest.fixture(scope="module")
def reference(
    tmp_path_factory: pytest.TempPathFactory, run_to_break: ExperimentConfig
) -> dict[str, Any]:
    """What an uninterrupted run of `run_to_break` decides (`tests.support.final_state`)."""
    return uninterrupted_state(tmp_path_factory.mktemp("uninterrupted"), run_to_break)

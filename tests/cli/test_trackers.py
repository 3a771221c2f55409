"""`--tracker` on `launch` and `resume`: what is refused before anything is written (the trackers
themselves: tests/orchestrator/test_tracking.py)."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from cli.app import app

runner = CliRunner()


@pytest.fixture
def without_mlflow(monkeypatch: pytest.MonkeyPatch) -> None:
    """As on a machine where the `mlflow` extra is not installed."""
    real = importlib.util.find_spec

    def find_spec(name: str, *args: Any, **kwargs: Any) -> Any:
        return None if name == "mlflow" else real(name, *args, **kwargs)

    monkeypatch.setattr(importlib.util, "find_spec", find_spec)


@pytest.mark.parametrize(
    "args",
    [
        ["launch", "--preset", "smoke", "--tracker", "mlflow"],
        ["launch", "--preset", "smoke", "--set", 'trackers=["mlflow"]'],
        ["resume", "1", "--tracker", "mlflow"],
    ],
)
def test_a_tracker_whose_package_is_missing_exits_2_and_writes_nothing(
    args: list[str], tmp_path: Path, without_mlflow: None
) -> None:
    db = tmp_path / "minsub.db"
    result = runner.invoke(app, [*args, "--db", str(db), "--storage", str(tmp_path / "runs")])
    assert result.exit_code == 2, result.output
    assert "tracker mlflow: the mlflow package is not installed" in result.stderr
    assert "pip install 'minsub-orch[mlflow]'" in result.stderr
    assert not db.exists() and not (tmp_path / "runs").exists()


@pytest.mark.parametrize("command", ["launch", "resume"])
def test_launch_and_resume_offer_the_trackers(command: str) -> None:
    result = runner.invoke(app, [command, "--help"], env={"COLUMNS": "200"})
    assert result.exit_code == 0
    assert "--tracker" in result.output and "tensorboard|mlflow" in result.output

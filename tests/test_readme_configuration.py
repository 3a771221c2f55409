"""The README's commands after its first run's walkthrough (configuration, trackers, a table of
demonstrations' costs), run in order in a fresh folder: apart from `tests/test_readme.py` so that
the suite's two processes run the two halves side by side."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from tests.test_readme import readme_parts, run_commands


@pytest.mark.slow
def test_the_configuration_commands_run(tmp_path: Path, ray_cluster: str) -> None:
    _, configuration = readme_parts()
    launches = [c for c in configuration if c.startswith("minsub-orch launch")]
    assert len(launches) >= 3, configuration
    run_commands(configuration, tmp_path, ray_cluster)
    assert any((tmp_path / "tracked" / "run-1" / "tb").iterdir())
    assert (tmp_path / "tracked" / "mlflow.db").stat().st_size > 0
    for db in ("minsub.db", "mine.db", "tracked.db"):
        with sqlite3.connect(tmp_path / db) as conn:
            assert conn.execute("SELECT state FROM runs WHERE id = 1").fetchone() == ("done",), db

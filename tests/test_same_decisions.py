"""`bench/same_decisions.py`, the check that a change leaves a run's decisions bit for bit, on a
copy of the committed quick-preset run (results/quick-sequential.db)."""

from __future__ import annotations

import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
RUN = REPO / "results" / "quick-sequential.db"
SHIFT = 1000


def _copy(tmp_path: Path, name: str) -> Path:
    copy = tmp_path / name
    with sqlite3.connect(RUN) as source, sqlite3.connect(copy) as target:
        source.backup(target)  # the WAL's pages too
    return copy


def _same(a: Path, b: Path) -> subprocess.CompletedProcess[str]:
    script = REPO / "bench" / "same_decisions.py"
    return subprocess.run(
        [sys.executable, str(script), str(a), str(b)], capture_output=True, text=True, check=False
    )


def _renumber_models(path: Path) -> None:
    """Every model id moved by SHIFT, wherever the checker reads one (as another run's order of
    results would number them)."""
    with sqlite3.connect(path) as db:
        db.execute(f"UPDATE models SET id = id + {SHIFT}, parent_id = parent_id + {SHIFT}")
        db.execute(f"UPDATE episodes SET model_id = model_id + {SHIFT}")
        db.execute(f"UPDATE pool_events SET model_id = model_id + {SHIFT}")
        for column in ("parent_model_id", "chosen_model_id", "best_model_id"):
            db.execute(f"UPDATE iterations SET {column} = {column} + {SHIFT}")
        db.execute(
            f"UPDATE runs SET best_model_id = best_model_id + {SHIFT}, "
            f"result = json_set(result, '$.model', json_extract(result, '$.model') + {SHIFT})"
        )


@pytest.fixture
def before(tmp_path: Path) -> Path:
    return _copy(tmp_path, "before.db")


def test_a_run_renumbered_holds_the_same_decisions(before: Path, tmp_path: Path) -> None:
    after = _copy(tmp_path, "after.db")
    _renumber_models(after)
    checked = _same(before, after)
    assert checked.returncode == 0, checked.stdout + checked.stderr
    assert "episodes     same" in checked.stdout


@pytest.mark.parametrize(
    ("change", "part"),
    [
        ("UPDATE episodes SET env_return = env_return + 1e-9 WHERE id = 7", "episodes"),
        ("UPDATE models SET return_mean = return_mean * 2 WHERE id = 3", "models"),
        ('UPDATE iterations SET gamma = 0.123 WHERE "index" = 1', "iterations"),
        ("UPDATE runs SET result = json_set(result, '$.report_gamma', 0.1)", "run"),
    ],
)
def test_any_other_change_is_a_different_decision(
    before: Path, tmp_path: Path, change: str, part: str
) -> None:
    after = _copy(tmp_path, "after.db")
    with sqlite3.connect(after) as db:
        assert db.execute(change).rowcount == 1
    checked = _same(before, after)
    assert checked.returncode == 1
    assert f"{part:12s} DIFFERENT" in checked.stdout

"""`bench/same_decisions.py`, the check that a change leaves a run's decisions bit for bit, on a
copy of the committed quick-preset run (results/quick-sequential.db)."""

from __future__ import annotations

import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support import copy_sqlite

REPO = Path(__file__).resolve().parent.parent
RUN = REPO / "results" / "quick-sequential.db"
SHIFT = 1000


def _copy(tmp_path: Path, name: str) -> Path:
    return copy_sqlite(RUN, tmp_path / name)


def _same(a: Path, b: Path, *options: str) -> subprocess.CompletedProcess[str]:
    script = REPO / "bench" / "same_decisions.py"
    return subprocess.run(
        [sys.executable, str(script), str(a), str(b), *options],
        capture_output=True,
        text=True,
        check=False,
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


def test_runs_names_the_run_of_each_database_and_no_other_runs_rows_are_compared(
    before: Path, tmp_path: Path
) -> None:
    """The run moved to id 36 of a database that also holds another run's models and episodes
    (a copy of its own under run 99): `--runs 1 36` finds it the same; without `--runs` the
    first run's rows are compared, the other run's never."""
    after = _copy(tmp_path, "after.db")
    _renumber_models(after)
    with sqlite3.connect(after) as db:
        for table in ("models", "iterations", "pool_events", "jobs"):
            db.execute(f"UPDATE {table} SET run_id = 36")
        db.execute("UPDATE runs SET id = 36")
        db.execute("CREATE TEMP TABLE m AS SELECT * FROM models")
        db.execute("UPDATE m SET id = id + 5000, run_id = 99, return_mean = 0.0")
        db.execute("INSERT INTO models SELECT * FROM m")
        db.execute("CREATE TEMP TABLE e AS SELECT * FROM episodes")
        db.execute("UPDATE e SET id = id + 100000, model_id = model_id + 5000, env_return = 0.0")
        db.execute("INSERT INTO episodes SELECT * FROM e")
    named = _same(before, after, "--runs", "1", "36")
    assert named.returncode == 0, named.stdout + named.stderr
    assert "models       same (14 entries)" in named.stdout
    assert _same(before, after).returncode == 0  # the first run of each: 1 and 36

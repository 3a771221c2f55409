"""`bench/bench_report_overhead.py`, what the reports added to a run's wall time, on copies of
the committed quick-preset run (results/quick-sequential.db, sequential selection)."""

from __future__ import annotations

import re
import sqlite3
import subprocess
import sys
from pathlib import Path

from tests.support import copy_sqlite

REPO = Path(__file__).resolve().parent.parent
RUN = REPO / "results" / "quick-sequential.db"


def _copy(tmp_path: Path) -> Path:
    return copy_sqlite(RUN, tmp_path / "run.db")


def _figures(db: Path) -> dict[str, float]:
    out = subprocess.run(
        [sys.executable, str(REPO / "bench" / "bench_report_overhead.py"), "--db", str(db)],
        capture_output=True,
        text=True,
        check=True,
        cwd=REPO,
    ).stdout
    patterns = {
        "batches": r"(\d+) batches of stage jobs",
        "delayed": r"stage jobs delayed by reports ([\d.]+) s",
        "final": r"final reports stage ([\d.]+) s",
        "added": r"added by the reports ([\d.]+) s",
    }
    return {k: float(m.group(1)) for k, p in patterns.items() if (m := re.search(p, out))}


def _shift(db: Path, sql: str) -> None:
    with sqlite3.connect(db) as conn:
        assert conn.execute(sql).rowcount == 1


def test_every_selection_round_is_a_batch_and_the_final_stage_follows_the_last_one(
    tmp_path: Path,
) -> None:
    """5 candidate batches and the 32 rounds; the final stage runs from the end of the last job
    that is not a report (a selection round of the last iteration) to the run's end."""
    db = _copy(tmp_path)
    with sqlite3.connect(db) as conn:
        # A round starts where a selection job was created more than a second after the one
        # before it in its iteration (a round's jobs are created together, rounds seconds apart).
        rounds = conn.execute(
            "SELECT count(*) FROM (SELECT created_at, lag(created_at) OVER (PARTITION BY "
            "iteration ORDER BY created_at) AS previous FROM jobs WHERE kind = 'selection') "
            "WHERE previous IS NULL OR julianday(created_at) - julianday(previous) > 1 / 86400.0"
        ).fetchone()[0]
        (final,) = conn.execute(
            "SELECT (julianday(r.updated_at) - julianday(max(j.finished_at))) * 86400 "
            "FROM runs r, jobs j WHERE j.kind NOT IN ('report', 'pool_report')"
        ).fetchone()
    figures = _figures(db)
    assert figures["batches"] == 5 + rounds == 37
    assert abs(figures["final"] - final) < 0.06
    assert abs(figures["added"] - figures["delayed"] - figures["final"]) < 0.06


def test_a_selection_round_that_waits_for_a_worker_counts_and_the_run_s_end_does(
    tmp_path: Path,
) -> None:
    """A round's second job started 10 s later adds 10 s to the delay; the run ending 5 s later
    adds 5 s to the final stage."""
    before = _figures(_copy(tmp_path))
    db = _copy(tmp_path)
    _shift(
        db,
        "UPDATE jobs SET started_at = strftime('%Y-%m-%d %H:%M:%f', started_at, '+10 seconds') "
        "WHERE kind = 'selection' AND iteration = 2 AND slot = 1",  # the round's last to start
    )
    _shift(
        db, "UPDATE runs SET updated_at = strftime('%Y-%m-%d %H:%M:%f', updated_at, '+5 seconds')"
    )
    after = _figures(db)
    assert abs(after["delayed"] - before["delayed"] - 10.0) < 0.06
    assert abs(after["final"] - before["final"] - 5.0) < 0.06

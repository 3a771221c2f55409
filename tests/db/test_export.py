"""`minsub-orch db export`: a finished run's database as one portable SQLite file that reads the
same as the original (every table but the run locks, the views of docs/SQL.md)."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import pytest
from sqlalchemy import text
from typer.testing import CliRunner

from cli.app import app
from db.engine import make_engine
from db.models import Base
from db.schema import current_revision, head_revision, upgrade
from tests.support import drive_inline, tiny_config

runner = CliRunner()


@pytest.fixture(scope="module")
def finished_db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("export")
    db = folder / "minsub.db"
    assert drive_inline(f"sqlite:///{db}", tiny_config(iterations=2), folder / "runs")[1] == "done"
    return db


def _counts(path: Path) -> dict[str, int]:
    with sqlite3.connect(path) as conn:
        return {
            t.name: conn.execute(f"SELECT COUNT(*) FROM {t.name}").fetchone()[0]
            for t in Base.metadata.sorted_tables
        }


def _read(*args: str) -> str:
    result = runner.invoke(app, list(args))
    assert result.exit_code == 0, result.output
    return result.stdout


def test_the_export_holds_every_row_but_the_locks(finished_db: Path, tmp_path: Path) -> None:
    out = tmp_path / "slim.db"
    printed = _read("db", "export", str(out), "--db", str(finished_db))
    original, copied = _counts(finished_db), _counts(out)
    assert original["episodes"] > 0 and original["support_sets"] > 0
    assert copied == original | {"run_locks": 0}
    assert "no model artifacts" in printed and str(out) in printed
    # One file: no write-ahead log beside it.
    assert not Path(f"{out}-wal").exists()
    with sqlite3.connect(out) as conn:
        assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "delete"


def test_the_export_reads_like_the_original(finished_db: Path, tmp_path: Path) -> None:
    out = tmp_path / "slim.db"
    _read("db", "export", str(out), "--db", str(finished_db))
    for args in (("status", "1", "--json"), ("pool", "1", "--format", "json")):
        assert json.loads(_read(*args, "--db", str(out))) == json.loads(
            _read(*args, "--db", str(finished_db))
        )
    query = "SELECT * FROM iteration_summary ORDER BY iteration"
    assert _read("sql", query, "--db", str(out), "--format", "json") == _read(
        "sql", query, "--db", str(finished_db), "--format", "json"
    )


def test_an_existing_target_is_refused(finished_db: Path, tmp_path: Path) -> None:
    out = tmp_path / "taken.db"
    out.write_bytes(b"mine")
    result = runner.invoke(app, ["db", "export", str(out), "--db", str(finished_db)])
    assert result.exit_code == 2 and "exists" in result.output
    assert out.read_bytes() == b"mine"


def test_an_older_database_exports_at_the_head_and_stays_as_it_is(tmp_path: Path) -> None:
    old = tmp_path / "old.db"
    engine = make_engine(f"sqlite:///{old}")
    upgrade(engine, revision="0006")
    with engine.begin() as conn:
        conn.execute(
            text(
                "INSERT INTO runs (config, seed, env_id, features, versions, state, created_at, "
                "updated_at) VALUES ('{}', 7, 'x', '[]', '{}', 'done', '2026-01-01', '2026-01-01')"
            )
        )
    out = tmp_path / "slim.db"
    _read("db", "export", str(out), "--db", str(old))
    assert current_revision(engine) == "0006"
    copy = make_engine(f"sqlite:///{out}")
    assert current_revision(copy) == head_revision()
    with copy.connect() as conn:
        assert conn.execute(text("SELECT seed, state FROM runs")).all() == [(7, "done")]

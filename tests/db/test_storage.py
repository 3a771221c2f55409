"""Storage contract tests, run against every backend: SQLite always, PostgreSQL where
`MINSUB_TEST_POSTGRES_URL` names a server (CI starts one; the `url` fixture is in conftest.py)."""

from __future__ import annotations

import csv
import io
import json
import socket
import threading
from pathlib import Path

import pytest
from sqlalchemy import Engine, exc, inspect, select, text

from db import repository
from db.engine import is_sqlite, make_engine, make_readonly_engine, session_scope
from db.models import Job, Run, RunLock, utcnow
from db.repository import STALE_AFTER, RunLockedError, acquire_lock, heartbeat, release_lock
from db.schema import SchemaError, check_schema, head_revision, upgrade
from db.views import views_for


def _run(session_url: str) -> int:
    engine = make_engine(session_url)
    with session_scope(engine) as s:
        run = Run(config={}, seed=0, env_id="x", features=["a"], versions={})
        s.add(run)
        s.flush()
        return run.id


def test_upgrade_creates_every_table_and_view(url: str) -> None:
    engine = make_engine(url)
    upgrade(engine)
    inspector = inspect(engine)
    assert {
        "runs",
        "iterations",
        "jobs",
        "models",
        "episodes",
        "episode_arrays",
        "pool_events",
        "support_sets",
        "run_locks",
    } <= set(inspector.get_table_names())
    views = views_for(engine.dialect.name)
    assert set(views) <= set(inspector.get_view_names())
    assert check_schema(engine) == head_revision()
    upgrade(engine)  # idempotent
    with engine.connect() as conn:
        for view in views:
            assert conn.execute(text(f"SELECT * FROM {view}")).fetchall() == []


def test_a_database_of_the_first_schema_upgrades_and_keeps_its_rows(url: str) -> None:
    engine = make_engine(url)
    upgrade(engine, revision="0001")
    assert check_schema(engine) == "0001"
    with engine.begin() as conn:  # the ORM knows only the head schema: write as 0001 did
        conn.execute(
            text(
                "INSERT INTO runs (state, config, seed, env_id, features, versions, created_at,"
                " updated_at) VALUES ('created', '{}', 0, 'x', '[\"a\"]', '{}', :now, :now)"
            ),
            {"now": utcnow()},
        )
        run_id = conn.execute(text("SELECT MAX(id) FROM runs")).scalar_one()
        conn.execute(
            text(
                "INSERT INTO jobs (run_id, kind, iteration, slot, seed, spec, state, attempts,"
                " created_at) VALUES (:run, 'candidate', 0, 0, 7, '{}', 'done', 1, :now)"
            ),
            {"run": run_id, "now": utcnow()},
        )
    upgrade(engine)
    assert check_schema(engine) == head_revision()
    with session_scope(engine) as s:
        job = s.scalars(select(Job)).one()
        assert (job.seed, job.state, job.attempts) == (7, "done", 1)
        # Older jobs have no training key, so they are never taken for a reused training.
        assert job.training_key is None and job.reused_job_id is None
    with engine.connect() as conn:
        for view in views_for(engine.dialect.name):
            conn.execute(text(f"SELECT * FROM {view}")).fetchall()


def test_a_database_of_a_newer_schema_is_refused(url: str) -> None:
    engine = make_engine(url)
    upgrade(engine)
    with engine.begin() as conn:
        conn.execute(text("UPDATE alembic_version SET version_num = '9999_from_the_future'"))
    with pytest.raises(SchemaError, match="newer version"):
        upgrade(engine)
    with pytest.raises(SchemaError, match="unknown to this minsub-orch"):
        check_schema(engine)


def test_session_scope_rolls_back_everything_on_error(url: str) -> None:
    engine = make_engine(url)
    upgrade(engine)
    run_id = _run(url)
    with pytest.raises(RuntimeError), session_scope(engine) as s:
        s.add(Job(run_id=run_id, kind="candidate", iteration=0, slot=0, seed=1, spec={}))
        s.flush()
        raise RuntimeError("crash in the middle of a write")
    with session_scope(engine) as s:
        assert s.scalars(select(Job)).all() == []


def test_a_job_is_unique_by_what_it_is(url: str) -> None:
    engine = make_engine(url)
    upgrade(engine)
    run_id = _run(url)
    with pytest.raises(exc.IntegrityError), session_scope(engine) as s:
        for _ in range(2):
            s.add(Job(run_id=run_id, kind="candidate", iteration=0, slot=0, seed=1, spec={}))
        s.flush()


def _locked(url: str, owner: str) -> tuple[Engine, int]:
    """A new run in the database at `url`, its lock taken by `owner`."""
    engine = make_engine(url)
    upgrade(engine)
    run_id = _run(url)
    with session_scope(engine) as s:
        acquire_lock(s, run_id, owner)
    return engine, run_id


def _make_stale(engine: Engine, run_id: int) -> None:
    """The run's lock as its holder's heartbeat left it long ago."""
    with session_scope(engine) as s:
        lock = s.get(RunLock, run_id)
        assert lock is not None
        lock.heartbeat_at = utcnow() - STALE_AFTER * 2


def test_the_lock_refuses_a_fresh_holder_and_takes_over_a_stale_one(url: str) -> None:
    engine, run_id = _locked(url, "elsewhere:1")
    with pytest.raises(RunLockedError), session_scope(engine) as s:
        acquire_lock(s, run_id, "here:2")
    _make_stale(engine, run_id)
    with session_scope(engine) as s:
        acquire_lock(s, run_id, "here:2")
        heartbeat(s, run_id, "here:2")
    with session_scope(engine) as s:
        lock = s.get(RunLock, run_id)
        assert lock is not None and lock.owner == "here:2"
        release_lock(s, run_id, "here:2")
    with session_scope(engine) as s:
        assert s.get(RunLock, run_id) is None


def test_a_coordinator_whose_lock_was_taken_over_is_told_at_its_heartbeat(url: str) -> None:
    engine, run_id = _locked(url, "frozen:1")
    _make_stale(engine, run_id)  # frozen past the staleness
    with session_scope(engine) as s:
        acquire_lock(s, run_id, "here:2")
    with (
        pytest.raises(RunLockedError, match="no longer holds its lock"),
        session_scope(engine) as s,
    ):
        heartbeat(s, run_id, "frozen:1")
    with session_scope(engine) as s:
        heartbeat(s, run_id, "here:2")
        lock = s.get(RunLock, run_id)
        assert lock is not None and lock.owner == "here:2"


def test_two_coordinators_that_find_a_lock_stale_do_not_both_take_it(
    url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """SQLite has no `FOR UPDATE`: a coordinator reads the lock, another takes it over and
    commits meanwhile, then the first tries to take it too and is refused."""
    if not is_sqlite(url):
        pytest.skip("PostgreSQL's FOR UPDATE makes the second wait for the first")
    engine, run_id = _locked(url, f"{socket.gethostname()}:999999999")  # a process gone from here

    owner_is_dead_here = repository._owner_is_dead_here
    looked: list[str] = []

    def the_other_takes_it_first(owner: str) -> bool:
        if not looked:  # this coordinator's look at the owner: the other takes the lock now
            looked.append(owner)
            with session_scope(make_engine(url)) as other:
                acquire_lock(other, run_id, "other:3")
        return owner_is_dead_here(owner)

    monkeypatch.setattr(repository, "_owner_is_dead_here", the_other_takes_it_first)
    with pytest.raises(RunLockedError, match="just taken"), session_scope(engine) as s:
        acquire_lock(s, run_id, "here:2")
    with session_scope(engine) as s:
        lock = s.get(RunLock, run_id)
        assert lock is not None and lock.owner == "other:3"


def test_the_readonly_engine_refuses_every_write(url: str) -> None:
    engine = make_engine(url)
    upgrade(engine)
    _run(url)
    readonly = make_readonly_engine(url)
    with readonly.connect() as conn:
        assert conn.execute(text("SELECT count(*) FROM runs")).scalar_one() == 1
    for statement in (
        "DELETE FROM runs",
        "UPDATE runs SET seed = 5",
        "DROP TABLE episodes",
        "CREATE TABLE t (x INTEGER)",
    ):
        with pytest.raises(exc.DBAPIError), readonly.begin() as conn:
            conn.execute(text(statement))
    with make_engine(url).connect() as conn:
        assert conn.execute(text("SELECT seed FROM runs")).scalar_one() == 0


def test_sqlite_runs_in_wal_mode_with_foreign_keys(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'wal.db'}"
    assert is_sqlite(url)
    engine = make_engine(url)
    with engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA journal_mode").scalar_one() == "wal"
        assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar_one() == 1
        assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar_one() > 0


def test_a_whole_run_and_the_reading_commands_work_on_every_backend(
    url: str, tmp_path: Path
) -> None:
    from typer.testing import CliRunner

    from cli.app import app
    from tests.support import drive_inline, final_state, tiny_config

    run_id, state = drive_inline(url, tiny_config(iterations=2), tmp_path)
    assert state == "done"
    assert len(final_state(url, run_id)["iterations"]) == 2
    runner = CliRunner()
    for args in (
        ["status", str(run_id), "--json"],
        ["pool", str(run_id)],
        ["sql", "SELECT count(*) AS n FROM pool_history", "--format", "json"],
    ):
        result = runner.invoke(app, [*args, "--db", url])
        assert result.exit_code == 0, (args, result.output)
    refused = runner.invoke(app, ["sql", "DELETE FROM episodes", "--db", url])
    assert refused.exit_code == 2 and "read-only" in refused.output
    # JSON columns (here through a view) have one shape on every backend: JSON values in
    # `json`, JSON text in a `csv` cell, whatever the backend's driver hands back.
    query = "SELECT iteration, weights, learner_features FROM iteration_summary ORDER BY iteration"
    as_json = runner.invoke(app, ["sql", query, "--format", "json", "--db", url])
    as_csv = runner.invoke(app, ["sql", query, "--format", "csv", "--db", url])
    assert as_json.exit_code == 0 and as_csv.exit_code == 0, (as_json.output, as_csv.output)
    rows = json.loads(as_json.stdout)
    features = {"time", "effort", "precision"}
    assert [r["iteration"] for r in rows] == [0, 1]
    assert all(set(r["weights"]) == set(r["learner_features"]) == features for r in rows)
    cells = list(csv.DictReader(io.StringIO(as_csv.stdout)))
    for row, cell in zip(rows, cells, strict=True):
        assert cell["weights"] == json.dumps(row["weights"])  # JSON text, not a Python repr
        assert json.loads(cell["learner_features"]) == row["learner_features"]


def test_a_savepoint_rolls_back_only_itself_and_the_rest_commits(url: str) -> None:
    """What the batched store of a wait's outcomes rests on (`orchestrator.outcomes`): a
    savepoint rolled back takes only its own writes with it, on SQLite as on a server."""
    engine = make_engine(url)
    upgrade(engine)
    with session_scope(engine) as s:
        kept = Run(config={}, seed=1, env_id="kept", features=["a"], versions={})
        s.add(kept)
        s.flush()  # before the first savepoint: the first write of the transaction
        with pytest.raises(RuntimeError), s.begin_nested():
            s.add(Run(config={}, seed=2, env_id="rolled back", features=["a"], versions={}))
            s.flush()
            raise RuntimeError("this outcome fails")
        with s.begin_nested():
            s.add(Run(config={}, seed=3, env_id="after", features=["a"], versions={}))
    with session_scope(engine) as s:
        assert sorted(r.env_id for r in s.scalars(select(Run))) == ["after", "kept"]


def test_a_transaction_whose_only_writes_are_in_a_savepoint_commits_at_its_end(url: str) -> None:
    """A first write inside a savepoint: on SQLite the driver's own transactions would have made
    the savepoint the transaction (its release a commit, an outer rollback undoing nothing)."""
    engine = make_engine(url)
    upgrade(engine)
    with pytest.raises(RuntimeError), session_scope(engine) as s:
        with s.begin_nested():
            s.add(Run(config={}, seed=1, env_id="x", features=["a"], versions={}))
        raise RuntimeError("the transaction fails after the savepoint")
    with session_scope(engine) as s:
        assert list(s.scalars(select(Run))) == []


def test_a_transaction_that_reads_then_writes_beside_another_writer_succeeds(url: str) -> None:
    """Two coordinators on one SQLite file (a sweep, two `resume`s): a session reads, another
    connection writes and commits meanwhile, then the first writes. Had the first session's
    transaction begun at its read (a deferred SQLite transaction), its write would fail at once
    ("database is locked": a stale snapshot, which no busy timeout waits out); ours begins at
    the first write (`db.engine`), so both commit."""
    if not is_sqlite(url):
        pytest.skip("SQLite's locking")
    first, second = make_engine(url), make_engine(url)
    upgrade(first)
    run_id = _run(url)
    failed: list[BaseException] = []

    def other_writer() -> None:
        try:
            with session_scope(second) as other:
                other.add(Run(config={}, seed=9, env_id="other", features=["a"], versions={}))
        except BaseException as err:
            failed.append(err)

    with session_scope(first) as s:
        run = s.get(Run, run_id)
        assert run is not None
        writer = threading.Thread(target=other_writer)
        writer.start()
        writer.join(timeout=30)  # it commits while this session holds what it read
        assert not writer.is_alive() and failed == []
        run.message = "written after the other writer committed"
    with session_scope(first) as s:
        assert {r.env_id for r in s.scalars(select(Run))} == {"x", "other"}
        assert s.get(Run, run_id).message == "written after the other writer committed"  # type: ignore[union-attr]

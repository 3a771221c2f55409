"""What `db.engine` promises when things go wrong (docs/DESIGN-NOTES.md, "A database that fails,
an artifact that is damaged"): `sql` writes nothing, whatever the statement, also when it
connects as a role that may write, on every backend; a transaction waits a while for a server it
cannot reach, then gives up."""

from __future__ import annotations

import json
import logging
import time
import uuid
from collections.abc import Iterator

import pytest
from sqlalchemy import exc, text
from sqlalchemy.engine import make_url
from typer.testing import CliRunner

import db.engine
from cli.app import app
from db.engine import is_sqlite, make_engine, resolve_url, session_scope
from db.models import Run
from db.schema import upgrade

WRITES = [
    "DELETE FROM runs",
    "WITH gone AS (DELETE FROM runs RETURNING id) SELECT * FROM gone",
    # Out of the read-only transaction, then a write: one statement at a time, or nothing.
    "COMMIT; DELETE FROM runs",
    "ROLLBACK; DELETE FROM runs",
    "SET TRANSACTION READ WRITE; DELETE FROM runs",
    "SELECT 1; DELETE FROM runs",
]


@pytest.fixture
def writer(url: str) -> Iterator[str]:
    """A database at the head schema holding one run, and the URL of a role that may write it:
    on SQLite the file itself, on PostgreSQL a login role, no superuser, granted every write on
    every table."""
    engine = make_engine(url)
    upgrade(engine)
    with session_scope(engine) as s:
        s.add(Run(config={}, seed=0, env_id="x", features=["a"], versions={}))
    if is_sqlite(url):
        yield url
        return
    role = f"minsub_writer_{uuid.uuid4().hex[:8]}"
    with engine.begin() as conn:
        conn.execute(text(f"CREATE ROLE {role} LOGIN"))
        conn.execute(text(f"GRANT ALL ON ALL TABLES IN SCHEMA public TO {role}"))
        conn.execute(text(f"GRANT ALL ON ALL SEQUENCES IN SCHEMA public TO {role}"))
    yield make_url(resolve_url(url)).set(username=role).render_as_string(hide_password=False)
    with engine.begin() as conn:
        conn.execute(text(f"DROP OWNED BY {role}"))
        conn.execute(text(f"DROP ROLE {role}"))
    engine.dispose()


def runs(url: str) -> int:
    with make_engine(url).connect() as conn:
        return int(conn.execute(text("SELECT count(*) FROM runs")).scalar_one())


def test_sql_refuses_every_write_of_a_role_that_may_write(writer: str) -> None:
    with make_engine(writer).begin() as conn:  # the role may write, outside `sql`
        assert conn.execute(text("UPDATE runs SET seed = seed")).rowcount == 1
    runner = CliRunner()
    read = runner.invoke(
        app,
        ["sql", "SELECT count(*) AS n FROM runs", "--format", "json"],
        env={"MINSUB_DB": writer},
    )
    assert read.exit_code == 0, read.output
    assert json.loads(read.stdout) == [{"n": 1}]
    for statement in WRITES:
        refused = runner.invoke(app, ["sql", statement, "--db", writer])
        assert refused.exit_code == 2, (statement, refused.output)
        assert "error:" in refused.output, statement
        assert runs(writer) == 1, statement


def test_a_transaction_waits_for_a_server_it_cannot_reach_then_raises(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    pytest.importorskip("psycopg", reason="the postgres extra is not installed")
    from tests.support import free_port

    monkeypatch.setattr(db.engine, "RECONNECT_FOR", 1.5)
    engine = make_engine(f"postgresql://nobody@127.0.0.1:{free_port()}/none")  # no one listens
    started = time.monotonic()
    with (
        caplog.at_level(logging.WARNING, logger="db.engine"),
        pytest.raises(exc.OperationalError),
        session_scope(engine),
    ):
        pytest.fail("the transaction ran without its connection")
    assert 1.5 <= time.monotonic() - started < 10
    assert "database unreachable" in caplog.text

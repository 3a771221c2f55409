"""Engines, the one session scope for writes, and the read-only connection for queries.

SQLite gets WAL, a busy timeout and foreign keys (docs/ARCHITECTURE.md, "Which table is written
where"), and its transactions are SQLAlchemy's, not the driver's (`make_engine`); any other
SQLAlchemy URL is used as given, with `pool_pre_ping`, and a transaction on it waits up to
`RECONNECT_FOR` for a server that cannot be reached (docs/DESIGN-NOTES.md, "A database that
fails").
"""

from __future__ import annotations

import logging
import os
import sqlite3
import time
from collections.abc import Iterator
from contextlib import contextmanager
from functools import partial
from pathlib import Path
from typing import Any

import orjson
from sqlalchemy import Connection, Engine, create_engine, event, exc
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session

from db.defaults import DB_ENV, DEFAULT_DB_URL

BUSY_TIMEOUT_MS = 30_000
RECONNECT_FOR = 30.0
"""Seconds a transaction waits for a database server it cannot reach (restarting, failing over)
before it raises; under the run lock's 60 s staleness (`db.repository.STALE_AFTER`), so that no
other coordinator takes a run over while its coordinator waits."""

log = logging.getLogger(__name__)


def resolve_url(url: str | None) -> str:
    """`--db` if given, else `$MINSUB_DB`, else `./minsub.db`; a bare path means SQLite (made
    absolute), and `postgresql://` means PostgreSQL through psycopg 3."""
    chosen = url or os.environ.get(DB_ENV) or DEFAULT_DB_URL
    if "://" not in chosen:
        chosen = f"sqlite:///{chosen}"
    parsed = make_url(chosen)
    if parsed.drivername == "postgresql":
        # psycopg 3 (the `postgres` extra), not SQLAlchemy's default psycopg2.
        chosen = parsed.set(drivername="postgresql+psycopg").render_as_string(hide_password=False)
    elif (
        parsed.get_backend_name() == "sqlite" and parsed.database and parsed.database != ":memory:"
    ):
        # Absolute, so that processes with another working directory (Tune trials) agree.
        chosen = parsed.set(database=str(Path(parsed.database).resolve())).render_as_string(
            hide_password=False
        )
    return chosen


def is_sqlite(url: str) -> bool:
    return make_url(url).get_backend_name() == "sqlite"


def _sqlite_wal(dbapi_conn: sqlite3.Connection, _record: Any) -> None:
    dbapi_conn.execute("PRAGMA journal_mode=WAL").close()


def _sqlite_pragmas(dbapi_conn: sqlite3.Connection, _record: Any) -> None:
    cursor = dbapi_conn.cursor()
    cursor.execute(f"PRAGMA busy_timeout={BUSY_TIMEOUT_MS}")
    cursor.execute("PRAGMA foreign_keys=ON")
    cursor.execute("PRAGMA synchronous=NORMAL")
    cursor.close()


def _sqlite_no_driver_transactions(dbapi_conn: sqlite3.Connection, _record: Any) -> None:
    # pysqlite opens a transaction itself, only before an INSERT, UPDATE or DELETE: a SAVEPOINT
    # before the first of those would begin (and its RELEASE commit) the transaction instead.
    # `_sqlite_begin_before_a_write` opens it, before a SAVEPOINT too.
    dbapi_conn.isolation_level = None


_WRITES = ("INSERT", "UPDATE", "DELETE", "REPLACE", "SAVEPOINT")


def _sqlite_begin_before_a_write(
    _conn: Connection, cursor: Any, statement: str, *_args: Any
) -> None:
    """Begin SQLite's transaction before its first write or savepoint, as the driver would
    before the first write, taking the write lock at once (waiting up to the busy timeout).
    Reads before it run outside a transaction, as with the driver's handling: a transaction
    that read, then writes after another connection committed, would fail at once with
    SQLITE_BUSY (a stale snapshot), which the busy timeout does not wait out."""
    dbapi_conn = cursor.connection
    if not dbapi_conn.in_transaction and statement.lstrip()[:9].upper().startswith(_WRITES):
        dbapi_conn.execute("BEGIN IMMEDIATE")


def make_engine(url: str | None = None, *, wal: bool = True) -> Engine:
    """A read-write engine for `url` (see `resolve_url`). `wal=False` for a reader: the journal
    mode is written into the SQLite file, which a reading command must leave as it is (a
    committed results database, the single portable file of `db export`).

    On SQLite the driver's own transaction handling is off and the engine begins a transaction
    before the first write or SAVEPOINT (`_sqlite_begin_before_a_write`), so that savepoints
    (`Session.begin_nested`) work as on a server; everything else is as the driver does it
    (reads and DDL outside a transaction until the first write)."""
    resolved = resolve_url(url)
    if is_sqlite(resolved):
        database = make_url(resolved).database
        if database and database != ":memory:":
            Path(database).parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(
            resolved,
            connect_args={"timeout": BUSY_TIMEOUT_MS / 1000},
            json_serializer=_dumps,
            json_deserializer=orjson.loads,
        )
        if wal:
            event.listen(engine, "connect", _sqlite_wal)
        event.listen(engine, "connect", _sqlite_pragmas)
        event.listen(engine, "connect", _sqlite_no_driver_transactions)
        event.listen(engine, "before_cursor_execute", _sqlite_begin_before_a_write)
        return engine
    return create_engine(
        resolved, pool_pre_ping=True, json_serializer=_dumps, json_deserializer=orjson.loads
    )


def _dumps(value: Any) -> str:
    # orjson: the hot path of an update over a large pool decodes one JSON object per episode.
    return orjson.dumps(value).decode()


def _json_column(raw: bytes) -> Any:
    """A SQLite value of a column declared JSON, decoded (text that is not JSON stays text)."""
    try:
        return orjson.loads(raw)
    except orjson.JSONDecodeError:
        return raw.decode(errors="replace")


# Applies only to connections opened with `detect_types`: `make_readonly_engine(decode_json=True)`.
sqlite3.register_converter("JSON", _json_column)


READ_PRAGMAS_WITH_ARGUMENT = frozenset(
    {
        "foreign_key_check",
        "foreign_key_list",
        "index_info",
        "index_list",
        "index_xinfo",
        "integrity_check",
        "quick_check",
        "table_info",
        "table_list",
        "table_xinfo",
    }
)
"""The pragmas whose argument names what to read (a table, an index): SQLite's authorizer sees
`PRAGMA x = v` and `PRAGMA x(v)` alike, and every other pragma with an argument sets something."""


def _read_only_authorizer(
    action: int, arg1: str | None, arg2: str | None, _db: str | None, _trigger: str | None
) -> int:
    """Deny what `mode=ro` and `query_only` let through: ATTACH (and VACUUM, VACUUM INTO, which
    attach) opens, and creates, another file read-write; a pragma with a value changes the
    connection (`query_only = OFF`). SQLite then fails the statement with "not authorized"."""
    if action == sqlite3.SQLITE_ATTACH:
        return sqlite3.SQLITE_DENY
    setting = arg2 is not None and (arg1 or "").lower() not in READ_PRAGMAS_WITH_ARGUMENT
    if action == sqlite3.SQLITE_PRAGMA and setting:
        return sqlite3.SQLITE_DENY
    return sqlite3.SQLITE_OK


def make_readonly_engine(url: str | None = None, *, decode_json: bool = False) -> Engine:
    """An engine on which no statement can change the database, or write any other file.

    SQLite is opened with `mode=ro` and `PRAGMA query_only`, and an authorizer refuses ATTACH
    and pragmas that set a value (`_read_only_authorizer`); other backends get a read-only
    transaction on every connection, and on PostgreSQL (psycopg) one statement per `execute`.
    With `decode_json` (for plain-SQL readers such as `sql`; the ORM decodes JSON itself and must
    not get it decoded twice), SQLite's columns of JSON type come back as Python objects, as the
    PostgreSQL driver returns them anyway: they are decoded by their declared type, which a view
    or a subquery that selects the column keeps.
    """
    resolved = resolve_url(url)
    if is_sqlite(resolved):
        database = make_url(resolved).database or ""
        if not Path(database).exists():
            raise FileNotFoundError(f"database {database!r} does not exist")
        # as_uri: percent-encoded, so that a `?` or `#` in the path is part of the file's name.
        uri = f"{Path(database).resolve().as_uri()}?mode=ro"

        def connect() -> sqlite3.Connection:
            conn = sqlite3.connect(
                uri,
                uri=True,
                timeout=BUSY_TIMEOUT_MS / 1000,
                detect_types=sqlite3.PARSE_DECLTYPES if decode_json else 0,
            )
            conn.execute("PRAGMA query_only=ON")
            conn.execute(f"PRAGMA busy_timeout={BUSY_TIMEOUT_MS}")
            conn.set_authorizer(_read_only_authorizer)  # after the pragmas above, which it denies
            return conn

        return create_engine("sqlite://", creator=connect)
    # psycopg sends a statement without parameters as a simple query, which may hold several:
    # "COMMIT; DELETE ..." would end the read-only transaction and write. Prepared (as every
    # statement is with a threshold of 0), a statement is one statement or refused.
    psycopg = make_url(resolved).get_driver_name() == "psycopg"
    connect_args = {"prepare_threshold": 0} if psycopg else {}
    engine = create_engine(resolved, pool_pre_ping=True, connect_args=connect_args)

    @event.listens_for(engine, "begin")
    def _read_only(conn: Any) -> None:
        conn.exec_driver_sql("SET TRANSACTION READ ONLY")

    return engine


@contextmanager
def session_scope(engine: Engine) -> Iterator[Session]:
    """The one way to write: commits on success, rolls back on any exception.

    On a server, the session holds its connection before the caller runs: a server that cannot
    be reached is waited for (`RECONNECT_FOR`) before anything is done, never in the middle of a
    transaction, so that no transaction runs twice; a connection lost in the middle raises."""
    session = _connected(engine)
    try:
        yield session
        session.commit()
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()


def _connected(engine: Engine) -> Session:
    """A new session with its connection checked out (and pinged): on SQLite at once, on a
    server tried every second for up to `RECONNECT_FOR` seconds."""
    # A plain Session: `sessionmaker` would make a Session subclass per call (docs/BENCHMARKS.md).
    factory = partial(Session, bind=engine, expire_on_commit=False)
    if engine.dialect.name == "sqlite":
        return factory()
    deadline = time.monotonic() + RECONNECT_FOR
    warned = False
    while True:
        session = factory()
        try:
            session.connection()
            return session
        except exc.OperationalError as err:
            session.close()
            if time.monotonic() >= deadline:
                raise
            if not warned:
                reason = str(err.orig).strip().splitlines()[0]
                log.warning("database unreachable (%s); retrying for %.0f s", reason, RECONNECT_FOR)
                warned = True
            time.sleep(1.0)

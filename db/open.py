"""How the commands open a database: to write (created and brought to the head schema), or one
that must already hold minsub-orch data (checked, or upgraded, before anything is read).

Every refusal is a typed error whose message is the one line a user sees.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from sqlalchemy import Engine, exc

from db.defaults import DB_ENV
from db.engine import make_engine, resolve_url
from db.schema import check_schema, upgrade


class DatabaseMissingError(FileNotFoundError):
    """A SQLite database that must exist does not (no run was launched there, or a wrong path)."""


class DatabaseUnavailableError(RuntimeError):
    """The database cannot be connected to (a server that is down, a path that cannot be
    written, wrong credentials)."""


class NotADatabaseError(DatabaseUnavailableError):
    """`--db` (or `$MINSUB_DB`) names a file that is not a SQLite database (a config, a JSON
    file): SQLite would refuse it only once a statement runs, in a traceback."""


SQLITE_HEADER = b"SQLite format 3\x00"
"""The first 16 bytes of every SQLite database file (an empty file is a new database)."""


def _sqlite_file(resolved: str) -> Path | None:
    """The file of a resolved SQLite URL (None for another backend), checked to be a database
    if it exists (`NotADatabaseError`), before any connection touches it."""
    if not resolved.startswith("sqlite:///"):
        return None
    path = Path(resolved.removeprefix("sqlite:///"))
    if not path.is_file() or path.stat().st_size == 0:
        return path
    try:
        with path.open("rb") as file:
            header = file.read(len(SQLITE_HEADER))
    except OSError as err:  # a file this user may not read
        raise DatabaseUnavailableError(f"cannot open database {path}: {err.strerror}") from err
    if header != SQLITE_HEADER:
        raise NotADatabaseError(f"{path} is not a SQLite database (named by --db or ${DB_ENV})")
    return path


@contextmanager
def _reachable(url: str | None) -> Iterator[None]:
    """Turn the driver's failure to connect into `DatabaseUnavailableError`."""
    try:
        yield
    except exc.OperationalError as err:
        raise DatabaseUnavailableError(
            f"cannot open database {resolve_url(url)}: {err.orig}"
        ) from err


def open_writable(url: str | None) -> Engine:
    """An engine on `url` (see `resolve_url`), created if new and upgraded to the head schema."""
    _sqlite_file(resolve_url(url))
    engine = make_engine(url)
    with _reachable(url):
        upgrade(engine)
    return engine


def _engine_on_existing(url: str | None, *, write: bool) -> Engine:
    """An engine on a database that must exist; without `write`, one that leaves a SQLite file
    in its journal mode (`make_engine(wal=False)`)."""
    resolved = resolve_url(url)
    path = _sqlite_file(resolved)
    # make_engine would create a missing SQLite file: a typo in --db must not leave one behind.
    if path is not None and not path.exists():
        raise DatabaseMissingError(
            f"database {resolved} does not exist (launch a run first, or pass --db)"
        )
    return make_engine(url, wal=write)


def open_existing(url: str | None, *, upgrade_schema: bool = False) -> Engine:
    """An engine on a database that must already hold minsub-orch data: at the head schema (what
    readers need, `SchemaError` otherwise), or brought to it with `upgrade_schema` (resume)."""
    engine = _engine_on_existing(url, write=upgrade_schema)
    with _reachable(url):
        check_schema(engine, allow_empty=False, require_head=not upgrade_schema)
        if upgrade_schema:
            upgrade(engine)
    return engine


def open_as_it_is(url: str | None) -> Engine:
    """An engine on a database that holds minsub-orch data at any schema this code knows, to be
    read as it is (`db export` copies it, then upgrades the copy)."""
    engine = _engine_on_existing(url, write=False)
    with _reachable(url):
        check_schema(engine, allow_empty=False)
    return engine


def upgrade_existing(url: str | None) -> tuple[str | None, str | None]:
    """Bring a database that holds minsub-orch data to the head schema (`db upgrade`); returns
    its schema revision before and after."""
    engine = _engine_on_existing(url, write=True)
    with _reachable(url):
        before = check_schema(engine, allow_empty=False)
        upgrade(engine)
        return before, check_schema(engine)

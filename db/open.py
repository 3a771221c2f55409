"""How the commands open a database: to write (created and brought to the head schema), or one
that must already hold minsub-orch data (checked, or upgraded, before anything is read).

Every refusal is a typed error whose message is the one line a user sees.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from sqlalchemy import Engine, exc

from db.engine import make_engine, resolve_url
from db.schema import check_schema, upgrade


class DatabaseMissingError(FileNotFoundError):
    """A SQLite database that must exist does not (no run was launched there, or a wrong path)."""


class DatabaseUnavailableError(RuntimeError):
    """The database cannot be connected to (a server that is down, a path that cannot be
    written, wrong credentials)."""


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
    engine = make_engine(url)
    with _reachable(url):
        upgrade(engine)
    return engine


def _engine_on_existing(url: str | None) -> Engine:
    resolved = resolve_url(url)
    # make_engine would create a missing SQLite file: a typo in --db must not leave one behind.
    if resolved.startswith("sqlite:///") and not Path(resolved.removeprefix("sqlite:///")).exists():
        raise DatabaseMissingError(
            f"database {resolved} does not exist (launch a run first, or pass --db)"
        )
    return make_engine(url)


def open_existing(url: str | None, *, upgrade_schema: bool = False) -> Engine:
    """An engine on a database that must already hold minsub-orch data: at the head schema (what
    readers need, `SchemaError` otherwise), or brought to it with `upgrade_schema` (resume)."""
    engine = _engine_on_existing(url)
    with _reachable(url):
        check_schema(engine, allow_empty=False, require_head=not upgrade_schema)
        if upgrade_schema:
            upgrade(engine)
    return engine


def open_as_it_is(url: str | None) -> Engine:
    """An engine on a database that holds minsub-orch data at any schema this code knows, to be
    read as it is (`db export` copies it, then upgrades the copy)."""
    engine = _engine_on_existing(url)
    with _reachable(url):
        check_schema(engine, allow_empty=False)
    return engine


def upgrade_existing(url: str | None) -> tuple[str | None, str | None]:
    """Bring a database that holds minsub-orch data to the head schema (`db upgrade`); returns
    its schema revision before and after."""
    engine = _engine_on_existing(url)
    with _reachable(url):
        before = check_schema(engine, allow_empty=False)
        upgrade(engine)
        return before, check_schema(engine)

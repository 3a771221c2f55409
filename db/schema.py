"""Schema versions: upgrade a new or older database to head; refuse a newer or unknown one."""

from __future__ import annotations

from pathlib import Path

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Engine, inspect

MIGRATIONS = Path(__file__).parent / "migrations"


class SchemaError(RuntimeError):
    """The database's schema is one this version of minsub-orch does not know."""


def _alembic_config() -> Config:
    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS))
    return config


def head_revision() -> str:
    head = ScriptDirectory.from_config(_alembic_config()).get_current_head()
    assert head is not None
    return head


def current_revision(engine: Engine) -> str | None:
    with engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


def check_schema(
    engine: Engine, *, allow_empty: bool = True, require_head: bool = False
) -> str | None:
    """The database's revision, after checking that this code knows it.

    Raises `SchemaError` for a revision this code does not know (a database written by a newer
    minsub-orch, or not by minsub-orch at all), for an empty database when not allowed, and,
    with `require_head` (what readers need: the models describe the head schema), for an older
    revision, saying how to upgrade it.
    """
    revision = current_revision(engine)
    if revision is None:
        if inspect(engine).get_table_names() and not allow_empty:
            raise SchemaError("the database has tables but no minsub-orch schema version")
        if not allow_empty:
            raise SchemaError("the database has no minsub-orch schema (no run was ever written)")
        return None
    known = {
        script.revision
        for script in ScriptDirectory.from_config(_alembic_config()).walk_revisions()
    }
    if revision not in known:
        raise SchemaError(
            f"the database has schema version {revision!r}, unknown to this minsub-orch "
            f"(it knows up to {head_revision()!r}); it was probably written by a newer version: "
            "upgrade minsub-orch"
        )
    if require_head and revision != head_revision():
        raise SchemaError(
            f"the database has schema version {revision!r}, older than this minsub-orch's "
            f"{head_revision()!r}: upgrade it with `minsub-orch db upgrade` (launch and resume "
            "upgrade it too)"
        )
    return revision


def upgrade(engine: Engine, *, revision: str = "head") -> None:
    """Bring the database to `revision`, by default the head (creating it when empty)."""
    check_schema(engine)
    if current_revision(engine) is None and inspect(engine).get_table_names():
        raise SchemaError("the database has tables but no minsub-orch schema version")
    config = _alembic_config()
    with engine.begin() as conn:
        config.attributes["connection"] = conn
        command.upgrade(config, revision)

"""A database as one portable SQLite file (`minsub-orch db export`): the runs a reader can query.

Every table's rows are copied, from SQLite or PostgreSQL at any schema this code knows, into a new
SQLite file that the same migrations bring to the head schema (so the views of docs/SQL.md are
there too). What is left out:
the run locks (a lock belongs to a live coordinator, not to the history), and the model artifacts,
which never were in the database: they are files under the storage folder, named by their sha256.
The copy keeps each model's hash and path, so `render` and `export` work on it wherever that
storage is at hand, and a reader without it has every number (episodes, iterations, pools,
support sets, results).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import Connection, Engine, MetaData, select, text

from db.engine import make_engine
from db.schema import VERSION_TABLE, check_schema, upgrade

_LEFT_OUT = frozenset({"run_locks", VERSION_TABLE})
_BATCH = 5_000


@dataclass(frozen=True)
class ExportSummary:
    """What `export_database` wrote."""

    path: Path
    rows: dict[str, int]
    """rows copied per table"""
    size_bytes: int


class ExportTargetExistsError(FileExistsError):
    """The export would overwrite a file."""


def export_database(source: Engine, target: Path) -> ExportSummary:
    """Copy every table of `source` but the run locks into a new SQLite database at `target`,
    then bring the copy to the head schema; refuses an existing `target`, never writes `source`.

    The copy is made at the source's own schema revision (tables as they are, reflected) and
    upgraded afterwards by the same migrations as any database, so an older database exports
    without being upgraded in place. Foreign keys are checked once at the end (`PRAGMA
    foreign_key_check`) instead of row by row: runs and models refer to each other."""
    if target.exists():
        raise ExportTargetExistsError(f"{target} exists: choose a new file or remove it")
    revision = check_schema(source, allow_empty=False)
    assert revision is not None  # allow_empty=False: a database without minsub-orch data raises
    destination = make_engine(f"sqlite:///{target.resolve()}")
    try:
        upgrade(destination, revision=revision)
        tables, written = MetaData(), MetaData()
        tables.reflect(source)
        written.reflect(destination)
        rows: dict[str, int] = {}
        with source.connect() as reader, destination.connect() as writer:
            _outside_a_transaction(writer, "PRAGMA foreign_keys=OFF")
            with writer.begin():
                for name, table in sorted(written.tables.items()):
                    if name in _LEFT_OUT:
                        continue
                    result = reader.execution_options(yield_per=_BATCH).execute(
                        select(*(tables.tables[name].c[c.name] for c in table.columns))
                    )
                    rows[name] = 0
                    for batch in result.mappings().partitions():
                        writer.execute(table.insert(), [dict(r) for r in batch])
                        rows[name] += len(batch)
                broken = writer.execute(text("PRAGMA foreign_key_check")).fetchall()
                if broken:
                    raise RuntimeError(f"the copy breaks foreign keys: {broken[:3]}")
        upgrade(destination)
        with destination.connect() as writer:
            # One self-contained file (no -wal beside it), compact: it is meant to be committed.
            _outside_a_transaction(writer, "PRAGMA journal_mode=DELETE")
            _outside_a_transaction(writer, "VACUUM")
    except BaseException:
        destination.dispose()
        target.unlink(missing_ok=True)
        raise
    destination.dispose()
    return ExportSummary(target, rows, target.stat().st_size)


def _outside_a_transaction(conn: Connection, statement: str) -> None:
    """A statement SQLite ignores or refuses inside a transaction: none is opened for a
    statement that does not write (`db.engine.make_engine`), so SQLAlchemy's autobegun one is
    empty and ends here."""
    conn.exec_driver_sql(statement)
    conn.commit()

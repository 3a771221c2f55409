"""What every command group shares: the options and the one way to fail."""

from __future__ import annotations

import errno
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, NoReturn

import typer

from cli.console import errors
from db.defaults import DB_ENV, DEFAULT_DB_URL
from orchestrator.artifacts import DEFAULT_STORAGE, STORAGE_ENV, STORAGE_SUFFIX
from orchestrator.preset_names import DEFAULT_PRESET, PRESETS
from orchestrator.tracker_names import TRACKER_NAMES

BAD_INPUT = 2
"""The exit code of every error a user can cause (bad input, a missing run, a locked run)."""
STORAGE_FAILED = 75
"""The exit code when what a command stores in fails under it: the database (a server gone, disk
full, locked past the busy timeout) or a file it writes (a full disk). What it stored is kept,
and the same command (for a run: `resume`) goes on once it works (sysexits' EX_TEMPFAIL)."""
RAY_LOST = 69
"""The exit code when `launch` or `resume` loses its own Ray (the raylet died under it): the run
is left interrupted, its finished trainings stored, and `resume` continues it (sysexits'
EX_UNAVAILABLE)."""
DISK_FULL = (errno.ENOSPC, errno.EDQUOT)
"""The errnos of a full disk and of a full quota."""

# typer reads the variables and shows them in --help; `db.engine.resolve_url` and
# `orchestrator.artifacts.storage_root` read the same ones for callers outside the CLI.
DbOption = Annotated[
    str | None,
    typer.Option(
        "--db",
        envvar=DB_ENV,
        show_envvar=True,
        help=f"SQLAlchemy URL or SQLite path; default ./{DEFAULT_DB_URL.removeprefix('sqlite:///')}",
    ),
]
StorageOption = Annotated[
    Path | None,
    typer.Option(
        "--storage",
        envvar=STORAGE_ENV,
        show_envvar=True,
        help=f"Artifact folder; default: the database's own, X{STORAGE_SUFFIX} beside a SQLite "
        f"file X.db (./{DEFAULT_STORAGE} for ./minsub.db), ./HOST-PORT-DATABASE{STORAGE_SUFFIX} "
        "for a server",
    ),
]
PresetOption = Annotated[
    str | None,
    typer.Option(
        "--preset",
        help=" | ".join(f"{p} (default)" if p == DEFAULT_PRESET else p for p in PRESETS),
    ),
]
WorkersOption = Annotated[
    int, typer.Option("--workers", min=1, help="Trainings at once (one CPU each).")
]
AddressOption = Annotated[
    str | None,
    typer.Option(
        "--address",
        envvar="RAY_ADDRESS",
        help="An existing Ray cluster (host:port); default: a local Ray.",
    ),
]


def _tracker_names(values: list[str] | None) -> list[str]:
    for value in values or []:
        if value not in TRACKER_NAMES:
            raise typer.BadParameter(f"{value!r} is not one of {', '.join(TRACKER_NAMES)}")
    return values or []


TrackerOption = Annotated[
    list[str] | None,
    typer.Option(
        "--tracker",
        metavar="|".join(TRACKER_NAMES),
        callback=_tracker_names,
        help="Also log the run there (repeatable; adds to the config's `trackers`): TensorBoard "
        "under the run's storage folder, MLflow at $MLFLOW_TRACKING_URI (default: "
        "`<storage>/mlflow.db`).",
    ),
]


def fail(message: str, code: int = BAD_INPUT) -> NoReturn:
    """Print `message` as one error line on stderr (never wrapped, brackets kept) and exit with
    `code`."""
    from rich.markup import escape

    errors.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def _user_error_types() -> tuple[type[Exception], ...]:
    """The errors a user can cause. Imported when an error is being handled, not before: a
    command that only reads must not load the config model (pydantic) for a `with`."""
    from db.export import ExportTargetExistsError
    from db.open import DatabaseMissingError, DatabaseUnavailableError
    from db.repository import IterationNotFoundError, RunLockedError, RunNotFoundError
    from db.schema import SchemaError
    from orchestrator.cluster import ClusterTokenError, ClusterUnreachableError
    from orchestrator.config import ConfigError

    return (
        ConfigError,
        SchemaError,
        RunNotFoundError,
        IterationNotFoundError,
        RunLockedError,
        ClusterUnreachableError,
        ClusterTokenError,
        DatabaseMissingError,
        DatabaseUnavailableError,
        ExportTargetExistsError,
        FileNotFoundError,
    )


@contextmanager
def user_errors() -> Iterator[None]:
    """Turn the errors a user can cause into one line and exit code 2."""
    try:
        yield
    except typer.Exit:
        raise
    except Exception as err:
        if isinstance(err, _user_error_types()):
            fail(str(err))
        raise


@contextmanager
def write_errors() -> Iterator[None]:
    """Turn a file that a command cannot write (`ArtifactWriteError`) into one line, and exit
    `STORAGE_FAILED` when the disk or a quota is full, else 2 (a folder it may not write is the
    user's to fix). A run's drive has its own message, with the `resume` command."""
    from orchestrator.artifacts import ArtifactWriteError

    try:
        yield
    except ArtifactWriteError as err:
        code = STORAGE_FAILED if err.errno in DISK_FULL else BAD_INPUT
        fail(f"cannot write {err.filename}: {_write_reason(err)}", code=code)


def _write_reason(err: OSError) -> str:
    """Why a file could not be written, in words: making its folder under a file says "File
    exists" (or "Not a directory"), which names neither the file nor what to do."""
    if err.errno in (errno.EEXIST, errno.ENOTDIR) and err.filename:
        for parent in Path(err.filename).parents:
            if parent.is_file():
                return f"{parent} is a file, not a folder"
    return err.strerror or str(err)

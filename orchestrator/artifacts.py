"""Model artifacts on disk: `<storage>/run-<id>/models/<sha256>.zip`, written atomically.

The name is the content hash (stored in the database too), so writing the same result twice,
as a resumed coordinator may, is harmless.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

from orchestrator.failpoints import disk_full

DEFAULT_STORAGE = "minsub-runs"
"""The artifact folder of the default database (`./minsub.db`), and of a caller that names none."""
STORAGE_SUFFIX = "-runs"
STORAGE_ENV = "MINSUB_STORAGE"
"""The environment variable that names the artifact folder when `--storage` is not given."""


def storage_root(path: str | Path | None = None, *, db: str | None = None) -> Path:
    """`--storage` if given, else `$MINSUB_STORAGE`, else the folder of the database `db` (a
    `--db` value; None: `$MINSUB_DB` or the default): `default_storage`."""
    if path or os.environ.get(STORAGE_ENV):
        return Path(path or os.environ[STORAGE_ENV])
    return default_storage(db)


def default_storage(db: str | None) -> Path:
    """The artifact folder of database `db` (as `--db` takes it): for a SQLite file `X.db`,
    `X-runs` beside it (`./minsub-runs` for the default `./minsub.db`); for a server,
    `./<host>-<port>-<database>-runs`. Run ids count per database: a folder shared by two would
    mix their `run-1`s and their run.log files."""
    # SQLAlchemy: only for the commands that open a database, not for `--help`.
    from sqlalchemy.engine import make_url

    from db.engine import resolve_url

    url = make_url(resolve_url(db))
    if url.get_backend_name() == "sqlite":
        if not url.database or url.database == ":memory:":
            return Path(DEFAULT_STORAGE)
        file = Path(url.database)
        return file.with_name(f"{file.stem}{STORAGE_SUFFIX}")
    where = [str(part) for part in (url.host, url.port) if part]
    name = "-".join([*where, url.database or url.get_backend_name()])
    return Path(name.replace(os.sep, "_") + STORAGE_SUFFIX)


def run_folder(root: Path, run_id: int) -> Path:
    return root / f"run-{run_id}"


class ArtifactWriteError(OSError):
    """A file could not be written (a full disk, a quota, a read-only or vanished mount, a
    missing folder): a model artifact, or a command's output; `errno` and `strerror` are the
    cause's, `filename` the file's path; nothing of it is left."""

    @classmethod
    def of(cls, err: OSError, path: str | Path) -> ArtifactWriteError:
        """`err` as the failure to write `path`, named by the caller: a write's error names no
        file (only an open's does), and an open's may name a temporary one."""
        return cls(err.errno, err.strerror or str(err), str(path))


@contextmanager
def written(path: Path) -> Iterator[Path]:
    """Write `path` whole or not at all: the body writes the temporary file it is given (same
    folder and suffix), which is renamed into place at the end and removed when anything fails,
    an `OSError` raised as `ArtifactWriteError`. The `ENOSPC` failpoint fails it at the end.

    >>> import tempfile
    >>> with written(Path(tempfile.mkdtemp()) / "a.txt") as tmp:
    ...     _ = tmp.write_text("whole")
    """
    tmp = path.with_name(f"{path.stem}.tmp{os.getpid()}{path.suffix}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        yield tmp
        disk_full()
        os.replace(tmp, path)
    except OSError as err:
        raise ArtifactWriteError.of(err, path) from err
    finally:
        if tmp.exists():  # gone once renamed, never made when its folder could not be
            tmp.unlink()


def content_path(folder: Path, digest: str) -> Path:
    """Where `write_artifact` puts the artifact of hash `digest` under `folder` (a run's
    storage): `folder/models/<digest>.zip`, resolved."""
    return (folder / "models" / f"{digest}.zip").resolve()


def write_artifact(folder: Path, data: bytes, digest: str) -> Path:
    """Write `data` as `folder/models/<digest>.zip`, whole or not at all (`written`)."""
    path = content_path(folder, digest)
    if path.exists():
        return path
    with written(path) as tmp:
        tmp.write_bytes(data)
    return path


class ArtifactDamagedError(FileNotFoundError):
    """A model's artifact is missing, or is no longer the model its hash names (truncated,
    overwritten): as good as missing."""


def read_artifact(path: Path, expected_hash: str) -> bytes:
    """The artifact's bytes, once they match their content hash (`workers.model_bytes.model_hash`):
    nothing loads an artifact that does not (`ArtifactDamagedError`)."""
    from workers.model_bytes import model_hash  # torch and SB3: not for the commands that only read

    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ArtifactDamagedError(f"artifact {path} is missing") from None
    try:
        digest = model_hash(data)
    except Exception:  # not a model artifact at all: a truncated zip, an entry missing
        digest = None
    if digest != expected_hash:
        raise ArtifactDamagedError(f"artifact {path} does not match its hash {expected_hash[:12]}")
    return data


def locate_artifact(recorded: Path, expected_hash: str, folder: Path) -> tuple[bytes, Path]:
    """The artifact's bytes, their hash checked, and where they are: at `recorded`, or else at
    its content-addressed path under `folder` (`content_path`), where a storage folder moved or
    copied to another path has it (another machine, `results/carry.py`). Raises
    `ArtifactDamagedError` when neither place holds it."""
    try:
        return read_artifact(recorded, expected_hash), recorded
    except ArtifactDamagedError as err:
        here = content_path(folder, expected_hash)
        if here == recorded.resolve() or not here.is_file():
            raise
        try:
            return read_artifact(here, expected_hash), here
        except ArtifactDamagedError:
            raise ArtifactDamagedError(f"{err}, nor does {here}") from None


def read_any_artifact(paths: Iterable[Path], expected_hash: str) -> bytes:
    """The artifact's bytes, their hash checked, from the first of `paths` that holds it whole:
    the copies of one artifact that several runs stored, each in its own folder, any of which
    will do. Raises `ArtifactDamagedError` naming each path when none does."""
    errors = []
    for path in dict.fromkeys(paths):
        try:
            return read_artifact(path, expected_hash)
        except ArtifactDamagedError as err:
            errors.append(str(err))
    raise ArtifactDamagedError("; ".join(errors) or f"no copy of artifact {expected_hash[:12]}")

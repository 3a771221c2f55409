"""Model artifacts on disk: `<storage>/run-<id>/models/<sha256>.zip`, written atomically.

The name is the content hash (stored in the database too), so writing the same result twice,
as a resumed coordinator may, is harmless.
"""

from __future__ import annotations

import os
from pathlib import Path

from orchestrator.failpoints import disk_full

DEFAULT_STORAGE = "minsub-runs"
STORAGE_ENV = "MINSUB_STORAGE"
"""The environment variable that names the artifact folder when `--storage` is not given."""


def storage_root(path: str | Path | None = None) -> Path:
    """`--storage` if given, else `$MINSUB_STORAGE`, else `./minsub-runs`."""
    return Path(path or os.environ.get(STORAGE_ENV) or DEFAULT_STORAGE)


def run_folder(root: Path, run_id: int) -> Path:
    return root / f"run-{run_id}"


class ArtifactWriteError(OSError):
    """An artifact could not be written (a full disk, a read-only or vanished mount): `errno`
    and `strerror` are the cause's, `filename` the artifact's path; nothing of it is left."""


def write_artifact(folder: Path, data: bytes, digest: str) -> Path:
    """Write `data` as `folder/models/<digest>.zip`, whole or not at all: through a temporary
    file renamed into place, which is removed when anything fails (`ArtifactWriteError`)."""
    path = folder / "models" / f"{digest}.zip"
    if path.exists():
        return path.resolve()
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tmp.open("wb") as file:
            file.write(data)
            disk_full()
        os.replace(tmp, path)
    except OSError as err:
        # A write's error names no file (only an open's does): say which artifact it was.
        raise ArtifactWriteError(err.errno, err.strerror or str(err), str(path)) from err
    finally:
        tmp.unlink(missing_ok=True)  # gone already once renamed
    return path.resolve()


class ArtifactDamagedError(FileNotFoundError):
    """A model's artifact is missing, or is no longer the model its hash names (truncated,
    overwritten): as good as missing."""


def read_artifact(path: Path, expected_hash: str) -> bytes:
    """The artifact's bytes, once they match their content hash (`workers.models.model_hash`):
    nothing loads an artifact that does not (`ArtifactDamagedError`)."""
    from workers.models import model_hash  # torch and SB3: not for the commands that only read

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

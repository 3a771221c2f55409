"""Model artifacts on disk are read only once they match their content hash
(`orchestrator.artifacts`; docs/CLUSTER.md, "Running it on a shared cluster")."""

from __future__ import annotations

from pathlib import Path

import pytest

from orchestrator.artifacts import (
    ArtifactDamagedError,
    ArtifactWriteError,
    read_artifact,
    write_artifact,
    written,
)
from tests.orchestrator.scripted import fake_model
from workers.model_bytes import model_hash


def test_an_artifact_is_read_only_when_it_is_the_model_its_hash_names(tmp_path: Path) -> None:
    data = fake_model(1)
    digest = model_hash(data)
    path = write_artifact(tmp_path, data, digest)
    assert read_artifact(path, digest) == data
    with pytest.raises(ArtifactDamagedError, match="does not match its hash"):
        read_artifact(path, model_hash(fake_model(2)))  # another model
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ArtifactDamagedError, match="does not match its hash"):
        read_artifact(path, digest)  # truncated: not a model at all
    path.unlink()
    with pytest.raises(ArtifactDamagedError, match="is missing"):
        read_artifact(path, digest)
    # What the CLI reports as one line with exit code 2, as any missing file.
    assert issubclass(ArtifactDamagedError, FileNotFoundError)


def test_written_replaces_a_file_whole_or_leaves_it_as_it_was(tmp_path: Path) -> None:
    out = tmp_path / "deep" / "figure.png"
    with written(out) as tmp:
        assert tmp.parent == out.parent and tmp.suffix == ".png"  # formats go by the suffix
        tmp.write_bytes(b"first")
    assert out.read_bytes() == b"first"
    with pytest.raises(RuntimeError), written(out) as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("the writer failed")
    assert out.read_bytes() == b"first"  # the old file stays, the temporary one is gone
    assert [p.name for p in out.parent.iterdir()] == ["figure.png"]
    with pytest.raises(ArtifactWriteError) as raised, written(out) as tmp:
        raise IsADirectoryError(21, "Is a directory")  # an OSError without a file name
    assert raised.value.filename == str(out)  # named after the file meant, not the temporary

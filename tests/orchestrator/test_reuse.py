"""Reusing finished trainings across runs of one database (`reuse_trainings`)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, NamedTuple

import pytest
from sqlalchemy import select

from db.engine import make_engine, session_scope
from db.models import Job, Model
from db.states import JobKind
from tests.support import InlineDispatcher, drive_inline, final_state, tiny_config
from workers import hyperparams as hp_mod
from workers.specs import JobSpec, TrainSpec


class JobRow(NamedTuple):
    id: int
    state: str
    attempts: int
    training_key: str | None
    reused_job_id: int | None


def jobs_of(url: str, run_id: int) -> dict[tuple[str, int, int], JobRow]:
    with session_scope(make_engine(url)) as s:
        jobs = s.scalars(select(Job).where(Job.run_id == run_id))
        return {
            (j.kind, j.iteration, j.slot): JobRow(
                j.id, j.state, j.attempts, j.training_key, j.reused_job_id
            )
            for j in jobs
        }


def test_the_same_config_again_trains_nothing_and_decides_the_same(
    db_url: str, tmp_path: Path
) -> None:
    config = tiny_config(iterations=2)
    first, _ = drive_inline(db_url, config, tmp_path / "storage")
    again = InlineDispatcher()
    second, state = drive_inline(db_url, config, tmp_path / "other-storage", again)
    assert state == "done"
    assert again.executions == []
    assert final_state(db_url, second) == final_state(db_url, first)
    trained, reused = jobs_of(db_url, first), jobs_of(db_url, second)
    assert trained.keys() == reused.keys()
    for key, job in reused.items():
        assert job.state == "done" and job.attempts == 0, key
        assert (
            job.reused_job_id == trained[key].id and job.training_key == trained[key].training_key
        )
    with session_scope(make_engine(db_url)) as s:
        models = list(s.scalars(select(Model).where(Model.run_id == second)))
        # The reused models live in the second run's own storage, so it stands alone.
        assert all(Path(m.artifact_path).is_relative_to(tmp_path / "other-storage") for m in models)
        selection = [[e for e in m.episodes if e.purpose == "selection"] for m in models]
        assert all(len(episodes) == config.eval_episodes for episodes in selection)


def test_a_run_that_differs_later_reuses_only_the_trainings_it_shares(
    db_url: str, tmp_path: Path
) -> None:
    drive_inline(db_url, tiny_config(iterations=3), tmp_path / "storage")
    # Without augmentation the pool, iteration 0's update and so iteration 1's candidates are the
    # same; iteration 2's differ (its update saw another working set).
    dispatcher = InlineDispatcher()
    second, state = drive_inline(
        db_url, tiny_config(iterations=3, augmentation=False), tmp_path / "storage", dispatcher
    )
    assert state == "done"
    jobs = jobs_of(db_url, second)
    reused = {key for key, job in jobs.items() if job.reused_job_id is not None}
    trainings = {key for key in jobs if not JobKind(key[0]).held_out}
    assert reused & trainings == {key for key in trainings if key[1] < 2}
    assert {("pool_report", -1, slot) for slot in range(3)} | {("report", 0, 0)} <= reused
    executed = {j.id for k, j in jobs.items() if not JobKind(k[0]).held_out and k[1] == 2}
    assert executed <= set(dispatcher.executions)
    assert set(dispatcher.executions) - executed <= {
        j.id for k, j in jobs.items() if JobKind(k[0]).held_out
    }


def _job(**train: Any) -> JobSpec:
    fields = {"env_id": tiny_config().env_id, "weights": {"time": 1.0}, "seed": 3, "timesteps": 256}
    return JobSpec(train=TrainSpec(**(fields | train)), eval_seeds=(11, 12))


def test_the_key_changes_with_what_changes_the_training(monkeypatch: pytest.MonkeyPatch) -> None:
    import workers.specs as specs

    spec = _job()
    key = spec.key(None)
    # Where it is stored and checkpoints is not what it is.
    elsewhere = dataclasses.replace(
        spec,
        parent_model_id=99,
        train=dataclasses.replace(spec.train, checkpoint_every=512, checkpoint_dir="x"),
    )
    assert elsewhere.key(None) == key
    assert spec.key("ab" * 32) != key
    assert _job(seed=4).key(None) != key
    assert dataclasses.replace(spec, eval_seeds=(1, 2, 3)).key(None) != key
    # The effective hyperparameters count, not how they were written...
    default_epochs = hp_mod.resolve(spec.train.algo, spec.train.env_id, {})["n_epochs"]
    assert _job(hyperparams={"n_epochs": default_epochs}).key(None) == key
    assert _job(hyperparams={"n_epochs": default_epochs + 1}).key(None) != key
    # ... and another torch trains again (Ray does not: it dispatches, it does not train).
    versions = specs.library_versions()
    monkeypatch.setattr(specs, "library_versions", lambda: versions | {"ray": "0.0.1"})
    assert spec.key(None) == key
    monkeypatch.setattr(specs, "library_versions", lambda: versions | {"torch": "0.0.1"})
    assert spec.key(None) != key


def test_the_stored_spec_reads_back_as_the_same_job() -> None:
    spec = dataclasses.replace(_job(hyperparams={"n_epochs": 3}), parent_model_id=7)
    stored = spec.to_json()
    assert JobSpec.from_json(stored) == spec
    # The stored form is the one every schema version has (no migration for the spec column).
    assert set(stored) == {
        "env_id", "algo", "weights", "seed", "timesteps", "hyperparams", "parent_model_id",
        "eval_seeds", "eval_env_ids", "checkpoint_every",
    }  # fmt: skip
    assert stored["hyperparams"] == {"n_epochs": 3}  # the overrides as given, not resolved


def test_the_key_of_a_job_is_the_earlier_formula_plus_the_evaluation_protocol() -> None:
    """The identity hash is schema 0002's training_key formula with `evaluation` added: jobs of
    earlier versions, evaluated in one shared env, are not reused (their episodes differ)."""
    import hashlib
    import json

    from workers.specs import EVALUATION_PROTOCOL, training_versions

    spec = _job()
    local = ("parent_model_id", "checkpoint_every")
    what = {k: v for k, v in spec.to_json().items() if k not in local}
    what["hyperparams"] = hp_mod.resolve(spec.train.algo, spec.train.env_id, {})
    what["parent_hash"] = None
    what["versions"] = training_versions()
    what["evaluation"] = EVALUATION_PROTOCOL
    assert spec.key(None) == hashlib.sha256(json.dumps(what, sort_keys=True).encode()).hexdigest()


def test_reuse_off_or_a_lost_or_damaged_artifact_trains_again(db_url: str, tmp_path: Path) -> None:
    config = tiny_config(iterations=1)
    first, _ = drive_inline(db_url, config, tmp_path / "storage")
    off = InlineDispatcher()
    second, _ = drive_inline(
        db_url, config.model_copy(update={"reuse_trainings": False}), tmp_path / "storage", off
    )
    assert len(off.executions) == len(jobs_of(db_url, second))  # reports too
    assert all(j.reused_job_id is None for j in jobs_of(db_url, second).values())
    # Both earlier runs' artifacts gone or damaged (one flipped byte): train.
    for folder in (tmp_path / "storage").iterdir():
        for i, artifact in enumerate(sorted((folder / "models").iterdir())):
            if i % 2:
                artifact.unlink()
            else:
                data = bytearray(artifact.read_bytes())
                data[len(data) // 2] ^= 0xFF
                artifact.write_bytes(bytes(data))
    lost = InlineDispatcher()
    third, state = drive_inline(db_url, config, tmp_path / "storage", lost)
    assert state == "done"
    # Every training runs again; a report of the same model bytes needs no artifact: reused.
    jobs = jobs_of(db_url, third)
    assert sorted(lost.executions) == sorted(
        j.id for k, j in jobs.items() if not JobKind(k[0]).held_out
    )
    assert all(j.reused_job_id is not None for k, j in jobs.items() if JobKind(k[0]).held_out)
    assert final_state(db_url, third) == final_state(db_url, first)


def test_a_reused_training_takes_any_stored_copy_of_its_artifact(
    db_url: str, tmp_path: Path
) -> None:
    """The first done job of a key is the one reused, but its run's folder may be gone (a new
    machine keeps only a later run's storage): a later run's copy of the same bytes will do."""
    config = tiny_config(iterations=1)
    first, _ = drive_inline(db_url, config, tmp_path / "storage")
    second, _ = drive_inline(db_url, config, tmp_path / "storage")
    assert any((tmp_path / "storage" / f"run-{second}" / "models").iterdir())  # its own copies
    for artifact in (tmp_path / "storage" / f"run-{first}" / "models").iterdir():
        artifact.unlink()
    again = InlineDispatcher()
    third, state = drive_inline(db_url, config, tmp_path / "storage", again)
    assert state == "done"
    assert again.executions == []
    firsts, thirds = jobs_of(db_url, first), jobs_of(db_url, third)
    assert all(job.reused_job_id == firsts[key].id for key, job in thirds.items())
    assert final_state(db_url, third) == final_state(db_url, first)
    with session_scope(make_engine(db_url)) as s:
        models = list(s.scalars(select(Model).where(Model.run_id == third)))
        assert models and all(Path(m.artifact_path).is_file() for m in models)

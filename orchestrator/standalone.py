"""Single models outside a run: trainings, renders, exports and behaviour clones (`minsub-orch
train`, `render`, `export`, `clone`)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import Engine

from db import repository as repo
from db.engine import session_scope
from db.models import Model
from db.states import ModelOrigin
from orchestrator.artifacts import (
    ArtifactWriteError,
    read_artifact,
    storage_root,
    write_artifact,
    written,
)
from orchestrator.config import ExperimentConfig
from orchestrator.demonstrators import NO_POLICY
from orchestrator.jobs import train_weights
from orchestrator.outcomes import episode_rows
from orchestrator.seeding import derive_seed, eval_seeds
from workers.cloning import clone, demonstrations
from workers.export import Exported, check_format, export_model
from workers.model_bytes import load_model
from workers.render import render_frames, video_format, write_video
from workers.training import TrainSpec, evaluate, train


def train_and_store(
    engine: Engine,
    spec: TrainSpec,
    *,
    episodes: int,
    storage: Path | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Train one policy, evaluate it on `episodes` seeds derived from its seed, and store it as a
    model of origin `train` (no run). Returns its id, mean costs and return."""
    env_id, algo, seed, weights = spec.env_id, spec.algo, spec.seed, dict(spec.weights)
    out = train(spec, progress=progress)
    seeds = eval_seeds(seed, episodes)
    records = evaluate(out.model, env_id, seeds)
    path = write_artifact(storage_root(storage) / "standalone", out.model, out.model_hash)
    with session_scope(engine) as session:
        model = Model(
            origin=ModelOrigin.TRAIN,
            algo=algo,
            env_id=env_id,
            weights=dict(weights),
            seed=seed,
            timesteps=out.timesteps,
            artifact_hash=out.model_hash,
            artifact_path=str(path),
            return_mean=float(np.mean([r.env_return for r in records])),
        )
        session.add(model)
        session.flush()
        repo.add_episodes(session, episode_rows(model.id, records, seeds))
        model_id = model.id
    components = list(records[0].costs)
    return {
        "model": model_id,
        "return": float(np.mean([r.env_return for r in records])),
        "costs": {c: float(np.mean([r.costs[c] for r in records])) for c in components},
    }


def stored_artifact(engine: Engine, model_id: int) -> tuple[bytes, str]:
    """A stored model's artifact bytes (checked against its hash) and its env id.

    Raises `LookupError` when the model does not exist or has no policy (a demonstrator of
    recorded play or of costs).
    """
    with session_scope(engine) as session:
        model = repo.get_model(session, model_id)  # LookupError when there is none
        if model.algo == NO_POLICY:
            raise LookupError(
                f"model {model_id} is a {model.origin} demonstrator: recorded episodes, no policy"
            )
        path, digest, env_id = Path(model.artifact_path), model.artifact_hash, model.env_id
    return read_artifact(path, digest), env_id


def render_model(
    engine: Engine,
    model_id: int,
    output: Path,
    *,
    seed: int = 0,
    max_steps: int | None = None,
    env_id: str | None = None,
    fmt: str | None = None,
) -> int:
    """Write a GIF or MP4 (`fmt`, default from `output`'s suffix) of one rollout of a stored
    model, on its own env or on `env_id` (same spaces, else `ValueError`); returns the number of
    frames rendered."""
    chosen = video_format(output, fmt)  # before any work: a bad format is a ValueError
    data, own_env = stored_artifact(engine, model_id)
    frames = render_frames(data, env_id or own_env, seed, max_steps=max_steps)
    with written(output) as tmp:
        write_video(frames, tmp, fmt=chosen)
    return len(frames)


def export_stored_model(engine: Engine, model_id: int, output: Path, fmt: str) -> Exported:
    """Export a stored model in layout `fmt` ("zoo" or "sb3", `workers.export`) under `output`.

    Raises `ValueError` for an unknown `fmt`, `LookupError` when the model does not exist,
    `ArtifactWriteError` when a file cannot be written (those written before it stay).
    """
    check_format(fmt)  # before reading anything
    data, _ = stored_artifact(engine, model_id)
    try:
        return export_model(data, output, fmt)
    except OSError as err:
        raise ArtifactWriteError.of(err, err.filename or output) from err


def clone_reference(
    engine: Engine, run_id: int, output: Path, *, episodes: int | None = None
) -> tuple[Exported, int, list[int]]:
    """Behaviour-clone run `run_id`'s R (`workers.cloning`): every member that is a policy,
    replayed on the first `episodes` of the run's selection seeds (default: as many as a
    decision may read, `selection.max_episodes`), fitted by the run's learner from the seed
    derived for "clone", and written under `output` as an `sb3` export (a `kind = "sb3"`
    demonstrator, `export --format sb3`'s files). Returns the export, the observation-action
    pairs and the members cloned. Reads the database only.

    Raises `LookupError` for an unknown run or one whose R is not all there yet."""
    with session_scope(engine) as session:
        run = repo.get_run(session, run_id)
        config = ExperimentConfig.model_validate(run.config)
        members = repo.reference_members(session, run_id)
        if not members:
            raise LookupError(f"run {run_id} has no reference pool yet (its pool is not done)")
        policies = config.pool.policy_ranks()
        stored = [repo.get_model(session, m.model_id) for m in members if m.member_rank in policies]
        artifacts = [(m.id, Path(m.artifact_path), m.artifact_hash) for m in stored]
    seeds = eval_seeds(config.seed, episodes or config.selection_rule().max_episodes)
    models = [load_model(read_artifact(path, digest)) for _, path, digest in artifacts]
    observations, actions = demonstrations(models, config.env_id, seeds)
    spec = TrainSpec(
        env_id=config.env_id,
        weights=train_weights(config, {}),
        seed=derive_seed(config.seed, "clone"),
        timesteps=1,  # validated (> 0), not trained: the clone's artifact records 0
        algo=config.algo,
        hyperparams=dict(config.hyperparams),
    )
    data = clone(observations, actions, spec)
    try:
        done = export_model(data, output, "sb3")
    except OSError as err:
        raise ArtifactWriteError.of(err, err.filename or output) from err
    return done, len(observations), [model_id for model_id, _, _ in artifacts]

"""Demonstrators brought in by the user (`[[pool.demonstrators]]`, docs/DEMONSTRATIONS.md), on the
coordinator's side.

- `check_demonstrators(config)`: read every one and check it against the run's env, F and
  learner, at config time (`config.load_config`): every problem is a `ConfigError` (exit 2)
  before anything is written.
- `load_demonstrators(config)`: the same reading, for `coordinator.create_run`, which then calls
  `store_demonstrators` inside its transaction: one `models` row and one `demonstrators` row per
  demonstrator; an `sb3` model's artifact and its evaluation-only pool job (it is evaluated on
  the run's selection seeds like a novice); the episodes of the others, stored as both their
  selection and their report episodes (they cannot be evaluated again).

The readers themselves are `workers.demonstrators`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from sqlalchemy.orm import Session

from db.models import Demonstrator, Model
from db.repository import add_episodes
from db.states import EpisodePurpose, JobKind, ModelOrigin
from orchestrator.artifacts import run_folder, write_artifact
from orchestrator.config import ConfigError, DemonstratorConfig, ExperimentConfig, resolved_features
from orchestrator.jobs import new_evaluation_jobs
from orchestrator.outcomes import episode_rows
from orchestrator.seeding import eval_seeds
from workers.demonstrators import (
    DemonstratorError,
    ImportedPolicy,
    fits_learner,
    import_sb3,
    read_actions,
    read_features,
    read_minari,
    sha256_of,
)
from workers.rollout import EpisodeRecord

ORIGINS = {
    "sb3": ModelOrigin.IMPORT_SB3,
    "actions": ModelOrigin.ACTIONS,
    "minari": ModelOrigin.MINARI,
    "features": ModelOrigin.FEATURES,
}
"""The `models.origin` of each demonstrator kind."""
NO_POLICY = "none"
"""`models.algo` of a demonstrator that has only its own episodes."""
MAX_STORED_SEED = 2**31 - 1
"""Larger reset seeds (Minari's automatic ones are 64-bit) are replayed, but stored as -1."""


@dataclass(frozen=True)
class Loaded:
    """One demonstrator, read and checked: a policy (`sb3`) or its own episodes."""

    rank: int
    config: DemonstratorConfig
    source: str
    """what `demonstrators.source` holds: the file or folder read (absolute), or a Minari id"""
    source_hash: str
    location: str
    """what `models.artifact_path` holds for a demonstrator without policy: the file or folder"""
    policy: ImportedPolicy | None = None
    episodes: tuple[EpisodeRecord, ...] = ()


def load_demonstrators(config: ExperimentConfig) -> list[Loaded]:
    """Every demonstrator of the config, read and checked against the env and F, by rank
    (`ConfigError` naming the demonstrator and, where there is one, the episode)."""
    first = len(config.pool.novices)
    features = resolved_features(config)
    loaded = []
    for i, demo in enumerate(config.pool.demonstrators):
        try:
            loaded.append(_load(first + i, demo, config.env_id, features))
        except DemonstratorError as exc:
            raise ConfigError(f"invalid config: pool.demonstrators[{demo.name}]: {exc}") from None
    return loaded


def _load(rank: int, demo: DemonstratorConfig, env_id: str, features: list[str]) -> Loaded:
    path = Path(demo.path).expanduser()
    if demo.kind == "minari":
        records, data = read_minari(demo.path, env_id)
        source = str(path.resolve()) if path.is_dir() else demo.path
        return Loaded(
            rank, demo, source, sha256_of(data), str(data.resolve()), None, tuple(records)
        )
    if not path.exists():
        raise DemonstratorError(f"no such file {demo.path!r}")
    if demo.kind == "sb3":
        norm = None if demo.vecnormalize is None else Path(demo.vecnormalize).expanduser()
        policy = import_sb3(path, env_id, algo=demo.algo, vecnormalize=norm)
        source = str(policy.source.resolve())
        return Loaded(rank, demo, source, policy.source_hash, source, policy)
    if demo.kind == "actions":
        records = read_actions(path, env_id)
    else:
        records = read_features(path, env_id, features)
    source = str(path.resolve())
    return Loaded(rank, demo, source, sha256_of(path), source, None, tuple(records))


def check_demonstrators(config: ExperimentConfig) -> None:
    """Read and check every demonstrator (`load_demonstrators`); with `initial_learner =
    "best_pool"`, every `sb3` one must also fit the run's learner, since iteration 0 may start
    from it (and a pool without a policy has nothing to start from)."""
    loaded = load_demonstrators(config)
    if not (config.warm_start and config.initial_learner == "best_pool"):
        return
    if not config.pool.policy_ranks():
        raise ConfigError(
            "invalid config: initial_learner = 'best_pool' needs a policy in the pool "
            "(a novice or an sb3 demonstrator)"
        )
    for item in loaded:
        if item.policy is None:
            continue
        try:
            fits_learner(
                item.policy.data,
                env_id=config.env_id,
                algo=config.algo,
                hyperparams=dict(config.hyperparams),
            )
        except DemonstratorError as exc:
            raise ConfigError(
                f"invalid config: pool.demonstrators[{item.config.name}]: initial_learner = "
                f"'best_pool' may start from it, but {exc}"
            ) from None


def store_demonstrators(
    session: Session,
    config: ExperimentConfig,
    *,
    run_id: int,
    storage_root: Path,
    loaded: list[Loaded],
) -> None:
    """Add the run's demonstrators to the caller's session (see the module docstring)."""
    selection = eval_seeds(config.seed, config.eval_episodes)
    for item in loaded:
        policy = item.policy
        location = item.location
        if policy is not None:
            folder = run_folder(storage_root, run_id)
            location = str(write_artifact(folder, policy.data, policy.model_hash))
        model = Model(
            run_id=run_id,
            job_id=None,
            origin=ORIGINS[item.config.kind],
            parent_id=None,
            algo=NO_POLICY if policy is None else policy.algo,
            env_id=config.env_id,
            weights={},
            seed=-1,
            timesteps=0 if policy is None else policy.timesteps,
            artifact_hash=item.source_hash if policy is None else policy.model_hash,
            artifact_path=location,
        )
        session.add(model)
        session.flush()
        session.add(
            Demonstrator(
                run_id=run_id,
                rank=item.rank,
                name=item.config.name,
                kind=item.config.kind,
                source=item.source,
                source_hash=item.source_hash,
                vecnormalize=(
                    None
                    if policy is None or policy.vecnormalize is None
                    else str(policy.vecnormalize.resolve())
                ),
                episodes=len(item.episodes) if policy is None else None,
                model_id=model.id,
            )
        )
        if policy is not None:
            new_evaluation_jobs(
                session,
                config,
                run_id=run_id,
                kind=JobKind.DEMONSTRATOR,
                iteration=-1,
                models={item.rank: model},
                seeds=selection,
            )
            continue
        for purpose in (EpisodePurpose.SELECTION, EpisodePurpose.REPORT):
            add_episodes(session, own_episode_rows(model.id, item.episodes, purpose))


def own_episode_rows(
    model_id: int, episodes: tuple[EpisodeRecord, ...], purpose: EpisodePurpose
) -> list[dict[str, object]]:
    """Rows of a demonstrator's own episodes: `seed_index` is the episode's position in its
    source, `seed` its reset seed (-1 for a cost table, or beyond `MAX_STORED_SEED`)."""
    rows = episode_rows(model_id, episodes, (), purpose)
    for i, row in enumerate(rows):
        row["seed_index"] = i
        if not 0 <= row["seed"] <= MAX_STORED_SEED:
            row["seed"] = -1
    return rows

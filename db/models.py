"""SQLAlchemy 2.0 typed models: the whole state of every run (docs/ARCHITECTURE.md, "Which table
is written where").

Per-feature and per-component values (weights, alphas, costs) are JSON objects keyed by name, so a
run with any feature set fits the same schema and SQL users read them with `json_extract`
(SQLite) or `->>` (PostgreSQL); see docs/SQL.md. The episodes are stored twice: one row each
(`episodes`, JSON costs) for people, and as arrays (`episode_arrays`) for the coordinator.
"""

from __future__ import annotations

from datetime import UTC, datetime
from enum import StrEnum
from typing import Any, ClassVar, TypeVar

from sqlalchemy import JSON, Dialect, ForeignKey, Index, Integer, String, Text, UniqueConstraint
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship
from sqlalchemy.types import TypeDecorator

from db.states import (
    EpisodePurpose,
    IterationState,
    JobKind,
    JobState,
    ModelOrigin,
    PoolEventKind,
    ResultKind,
    RunState,
)


def utcnow() -> datetime:
    return datetime.now(UTC).replace(tzinfo=None)


E = TypeVar("E", bound=StrEnum)


class StoredEnum(TypeDecorator[E]):
    """A `StrEnum` kept as its plain string (the column type every schema version has), read back
    as the member: no database enum type, so no migration, and an unknown string fails loudly."""

    impl = String
    cache_ok = True

    def __init__(self, enum: type[E], length: int = 20) -> None:
        super().__init__(length)
        self.enum = enum
        # A dict lookup per cell: `enum(value)` costs far more, 76 calls per stored job
        # (docs/BENCHMARKS.md, the coordinator's profile at 64 workers).
        self._members: dict[str, E] = {member.value: member for member in enum}

    def _member(self, value: E | str) -> E:
        try:
            return self._members[value]
        except KeyError:
            raise ValueError(f"{value!r} is not a valid {self.enum.__name__}") from None

    def process_bind_param(self, value: E | str | None, dialect: Dialect) -> str | None:
        return None if value is None else self._member(value).value

    def process_result_value(self, value: str | None, dialect: Dialect) -> E | None:
        return None if value is None else self._member(value)


JSON_OR_NULL = JSON(none_as_null=True)
"""A JSON column whose Python None is SQL's NULL (not the JSON value null), so that SQL's
`IS NULL` finds what holds nothing (migration 0010 turned the stored JSON nulls into NULL)."""


class Base(DeclarativeBase):
    type_annotation_map: ClassVar[dict[Any, Any]] = {
        dict[str, Any]: JSON_OR_NULL,
        list[Any]: JSON_OR_NULL,
    }


class Run(Base):
    """One MinSub experiment: its config, seed, feature scales and lifecycle state."""

    __tablename__ = "runs"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str | None] = mapped_column(String(200))
    state: Mapped[RunState] = mapped_column(StoredEnum(RunState), default=RunState.CREATED)
    config: Mapped[dict[str, Any]]
    seed: Mapped[int]
    env_id: Mapped[str] = mapped_column(String(200))
    features: Mapped[list[Any]]
    scales: Mapped[list[Any] | None]
    versions: Mapped[dict[str, Any]]
    message: Mapped[str | None] = mapped_column(Text)
    best_model_id: Mapped[int | None]
    """the run's result (ALGORITHM.md section 5); no foreign key, to keep the schema acyclic"""
    result: Mapped[dict[str, Any] | None]
    """the result model measured on the final report episodes (section 7.1; `status --json`'s
    `result`): written once, when the run is done"""
    result_kind: Mapped[ResultKind | None] = mapped_column(StoredEnum(ResultKind))
    """which kind of model `best_model_id` is (ALGORITHM.md 7.2): the best-so-far learner, or a
    learner of the final retraining; null until the run's result model is decided"""
    final_choice: Mapped[dict[str, Any] | None]
    """the final retraining's decision (`orchestrator.decisions.FinalChoice.as_json`): its best
    learner and the best-so-far model, the gamma and J each was scored at, on how many
    selection episodes; null without a final retraining"""
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(default=utcnow, onupdate=utcnow)

    iterations: Mapped[list[Iteration]] = relationship(
        back_populates="run", order_by="Iteration.index"
    )


class Iteration(Base):
    """One MinSub iteration t (ALGORITHM.md section 5): inputs, chosen learner, update, metrics.

    The row is created with `w`, `alpha` and `eta` when its candidate jobs are scheduled
    (state `training`); the rest is written in the one transaction that applies the update
    (state `updated`).
    """

    __tablename__ = "iterations"
    __table_args__ = (UniqueConstraint("run_id", "index"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    index: Mapped[int]
    state: Mapped[IterationState] = mapped_column(
        StoredEnum(IterationState), default=IterationState.TRAINING
    )
    weights: Mapped[dict[str, Any]]
    alphas: Mapped[dict[str, Any]]
    eta: Mapped[float]
    parent_model_id: Mapped[int | None] = mapped_column(ForeignKey("models.id"))
    chosen_model_id: Mapped[int | None] = mapped_column(ForeignKey("models.id"))
    chosen_candidate: Mapped[int | None]
    learner_features: Mapped[dict[str, Any] | None]
    subdominance: Mapped[float | None]
    weights_next: Mapped[dict[str, Any] | None]
    alphas_next: Mapped[dict[str, Any] | None]
    support_counts: Mapped[dict[str, Any] | None]
    support_counts_next: Mapped[dict[str, Any] | None]
    gamma: Mapped[float | None]
    gamma_exact: Mapped[float | None]
    gamma_strict: Mapped[float | None]
    gamma_per_feature: Mapped[dict[str, Any] | None]
    return_mean: Mapped[float | None]
    return_std: Mapped[float | None]
    return_iqm: Mapped[float | None]
    chosen_return: Mapped[float | None]
    best_model_id: Mapped[int | None] = mapped_column(ForeignKey("models.id"))
    best_iteration: Mapped[int | None]
    n_candidates_done: Mapped[int | None]
    chosen_subdominance: Mapped[float | None]
    """J of the chosen model's own features at alpha_t (what best-so-far compares); equal to
    `subdominance` unless `combine = mean`, where `subdominance` is the mixture's"""
    mixture_gamma: Mapped[float | None]
    """`combine = mean`: gamma of the mixed learner that drove the update (`gamma` is the chosen
    model's own); null otherwise"""
    confident_gamma: Mapped[float | None]
    """sequential selection (ALGORITHM.md 7.2): the chosen model's gamma counting only the rows of
    R on which every margin holds at the selection confidence; what best-so-far and the stop
    rule read there. Null under the fixed rule, where they read `gamma`"""
    selection_episodes: Mapped[dict[str, Any] | None]
    """per candidate slot, the selection episodes the learner choice compared it on (M under
    the fixed rule; more after selection rounds, fewer than the leader's once it left)"""
    chosen_episodes: Mapped[int | None]
    """the selection episodes the chosen model's f*, gamma and the best-so-far comparison read
    (its contest's, or more where its gamma of 1 on the means was tested further)"""
    report_episodes: Mapped[int | None]
    """held-out report episodes the chosen model and R were compared on (section 7.1)"""
    report_gamma: Mapped[float | None]
    report_gamma_exact: Mapped[float | None]
    report_gamma_strict: Mapped[float | None]
    report_gamma_per_feature: Mapped[dict[str, Any] | None]
    report_return_mean: Mapped[float | None]
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    updated_at: Mapped[datetime | None] = mapped_column(default=None, onupdate=utcnow)

    run: Mapped[Run] = relationship(back_populates="iterations")


class Job(Base):
    """One training (+ evaluation) task: `pending -> running -> done | failed`.

    `(run_id, kind, iteration, slot)` is what the job *is*; everything that orders or breaks
    ties uses it, never the row id (ALGORITHM.md section 8).
    """

    __tablename__ = "jobs"
    __table_args__ = (
        UniqueConstraint("run_id", "kind", "iteration", "slot"),
        Index("ix_jobs_run_state", "run_id", "state"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    kind: Mapped[JobKind] = mapped_column(StoredEnum(JobKind))
    iteration: Mapped[int]
    """the iteration index for candidates; -1 for pool initialisation"""
    slot: Mapped[int]
    """candidate index i, or the pool slot p"""
    seed: Mapped[int]
    spec: Mapped[dict[str, Any]]
    state: Mapped[JobState] = mapped_column(StoredEnum(JobState), default=JobState.PENDING)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    started_at: Mapped[datetime | None]
    finished_at: Mapped[datetime | None]
    ray_task_id: Mapped[str | None] = mapped_column(String(100))
    host: Mapped[str | None] = mapped_column(String(200))
    node_id: Mapped[str | None] = mapped_column(String(100))
    worker_started_at: Mapped[datetime | None]
    """when the worker began the attempt that produced the result (the worker's clock, UTC)"""
    worker_finished_at: Mapped[datetime | None]
    """when that worker finished it; `started_at` / `finished_at` are the coordinator's clock"""
    train_seconds: Mapped[float | None]
    eval_seconds: Mapped[float | None]
    resumed_from: Mapped[int | None]
    """timesteps of the checkpoint the training continued from (0: from the start)"""
    error: Mapped[str | None] = mapped_column(Text)
    traceback: Mapped[str | None] = mapped_column(Text)
    log_tail: Mapped[str | None] = mapped_column(Text)
    """the last lines the failed attempt printed, logged or warned (`workers.logtail`)"""
    model_id: Mapped[int | None]
    """the model this job produced (models.job_id points back, with a foreign key); for a
    report job, the model it evaluated"""
    training_key: Mapped[str | None] = mapped_column(String(64), index=True)
    """sha256 of what the training is: its spec with the parent named by artifact hash (see
    `workers.specs.JobSpec.key`); equal keys in any run of the database are one
    training"""
    reused_job_id: Mapped[int | None]
    """the done job (of this or another run) whose model and episodes this job took instead of
    training again (`reuse_trainings`); null for a job that trained"""


class Model(Base):
    """A trained policy; its artifact (SB3 zip + normalisation stats) lives on disk by hash."""

    __tablename__ = "models"

    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int | None] = mapped_column(ForeignKey("runs.id", ondelete="SET NULL"))
    job_id: Mapped[int | None] = mapped_column(ForeignKey("jobs.id", ondelete="SET NULL"))
    origin: Mapped[ModelOrigin] = mapped_column(StoredEnum(ModelOrigin))
    parent_id: Mapped[int | None] = mapped_column(ForeignKey("models.id"))
    algo: Mapped[str] = mapped_column(String(10))
    env_id: Mapped[str] = mapped_column(String(200))
    weights: Mapped[dict[str, Any]]
    seed: Mapped[int]
    timesteps: Mapped[int]
    artifact_hash: Mapped[str] = mapped_column(String(64), index=True)
    artifact_path: Mapped[str] = mapped_column(Text)
    features: Mapped[dict[str, Any] | None]
    """normalised mean feature vector f* under its run's features and scales"""
    return_mean: Mapped[float | None]
    """mean environment return (all weights 1) over its evaluation episodes"""
    created_at: Mapped[datetime] = mapped_column(default=utcnow)

    episodes: Mapped[list[Episode]] = relationship(back_populates="model", order_by="Episode.id")


class Episode(Base):
    """One evaluation episode of a model: raw component costs, length and how it ended."""

    __tablename__ = "episodes"
    __table_args__ = (Index("ix_episodes_model", "model_id"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    model_id: Mapped[int] = mapped_column(ForeignKey("models.id", ondelete="CASCADE"))
    env_id: Mapped[str] = mapped_column(String(200))
    seed: Mapped[int]
    seed_index: Mapped[int]
    """position of the seed in the run's selection seeds (the trajectory id), or in its report
    seeds for a report episode"""
    purpose: Mapped[EpisodePurpose] = mapped_column(
        StoredEnum(EpisodePurpose), default=EpisodePurpose.SELECTION
    )
    """`selection` (decisions read these) or `report` (held out, only reported)"""
    length: Mapped[int]
    horizon: Mapped[int]
    env_return: Mapped[float]
    outcome: Mapped[str] = mapped_column(String(20))
    costs: Mapped[dict[str, Any]]

    model: Mapped[Model] = relationship(back_populates="episodes")


class EpisodeArrays(Base):
    """The episodes of one (model, env, purpose) as columns: what the coordinator reads
    (`repository.episodes_of`), one row instead of one per episode and no JSON to decode.

    Written from the `episodes` rows in the transaction that adds them
    (`repository.add_episodes`), so both always hold the same episodes; ordered by seed index
    (ties: by episode id). The arrays are little-endian: int64 (`seed_index`, `lengths`,
    `horizons`), uint8 (`failed`: the outcome is `failure`), float64 (`returns`, and `costs`,
    `(count, len(components))` row-major, NaN where an episode's JSON had no such component or
    a null). See docs/DESIGN-NOTES.md, "Episodes as arrays".
    """

    __tablename__ = "episode_arrays"
    __table_args__ = (UniqueConstraint("model_id", "env_id", "purpose"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    model_id: Mapped[int] = mapped_column(ForeignKey("models.id", ondelete="CASCADE"))
    env_id: Mapped[str] = mapped_column(String(200))
    purpose: Mapped[EpisodePurpose] = mapped_column(StoredEnum(EpisodePurpose))
    count: Mapped[int]
    """episodes in the arrays"""
    components: Mapped[list[Any]]
    """the names of the columns of `costs`, in the order first met"""
    seed_index: Mapped[bytes]
    lengths: Mapped[bytes]
    horizons: Mapped[bytes]
    failed: Mapped[bytes]
    returns: Mapped[bytes]
    costs: Mapped[bytes]


class PoolEvent(Base):
    """A model joins or leaves the working demonstration set D (ALGORITHM.md section 6)."""

    __tablename__ = "pool_events"
    __table_args__ = (Index("ix_pool_events_run", "run_id", "iteration"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    iteration: Mapped[int]
    """-1 for the initial pool; t for changes made after iteration t"""
    model_id: Mapped[int] = mapped_column(ForeignKey("models.id"))
    member_rank: Mapped[int]
    """demonstrator order key: pool slot p for novices, P + t for the learner of iteration t"""
    event: Mapped[PoolEventKind] = mapped_column(StoredEnum(PoolEventKind, 10))
    reason: Mapped[str] = mapped_column(Text)


class SupportSet(Base):
    """The support vectors of one feature at alpha_t (ALGORITHM.md section 4), as parallel arrays.

    One row per (iteration, feature) rather than one per support vector: an iteration over a
    pool of 100,000 trajectory demonstrations has hundreds of thousands of them. The view
    `support_vectors` expands the arrays into one row per (iteration, feature, demonstration).
    """

    __tablename__ = "support_sets"
    __table_args__ = (UniqueConstraint("iteration_id", "feature"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    iteration_id: Mapped[int] = mapped_column(ForeignKey("iterations.id", ondelete="CASCADE"))
    feature: Mapped[str] = mapped_column(String(100))
    count: Mapped[int]
    demonstrations: Mapped[list[Any]]
    """indices j in the working set D, in member order (see PoolEvent.member_rank)"""
    model_ids: Mapped[list[Any]]
    """the model each demonstration belongs to"""
    seed_indices: Mapped[list[Any]]
    """the episode of each demonstration in trajectories mode; null in models mode"""
    hinges: Mapped[list[Any]]
    """hinge values max(alpha_k d_jk + 1, 0), all positive"""


class Demonstrator(Base):
    """A member of the reference pool R that the user brought in (`[[pool.demonstrators]]`,
    docs/DEMONSTRATIONS.md): where it came from. Written once, by `coordinator.create_run`."""

    __tablename__ = "demonstrators"
    __table_args__ = (UniqueConstraint("run_id", "rank"), UniqueConstraint("run_id", "name"))

    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    rank: Mapped[int]
    """its member rank in R (novices first, then demonstrators, in config order)"""
    name: Mapped[str] = mapped_column(String(200))
    kind: Mapped[str] = mapped_column(String(20))
    """`sb3`, `actions`, `minari` or `features` (the config's `kind`)"""
    source: Mapped[str] = mapped_column(Text)
    """the file or folder it was read from (absolute), or the Minari dataset id as given"""
    source_hash: Mapped[str] = mapped_column(String(64))
    """sha256 of the source file (of every file, by relative path, for a folder)"""
    vecnormalize: Mapped[str | None] = mapped_column(Text)
    """`sb3`: the VecNormalize pickle read with the model (absolute), if any"""
    episodes: Mapped[int | None]
    """how many episodes the source held (null for `sb3`: it is evaluated on the run's seeds)"""
    model_id: Mapped[int] = mapped_column(ForeignKey("models.id"))
    """its `models` row (origin `import_sb3`, `actions`, `minari` or `features`)"""
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class RunLock(Base):
    """The coordinator's lock on a run, kept fresh by a heartbeat."""

    __tablename__ = "run_locks"

    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), primary_key=True)
    owner: Mapped[str] = mapped_column(String(200))
    acquired_at: Mapped[datetime] = mapped_column(default=utcnow)
    heartbeat_at: Mapped[datetime] = mapped_column(default=utcnow)

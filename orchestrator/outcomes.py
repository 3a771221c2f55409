"""What happens to a job, written down: loaded for the runner, reused, submitted, its result
stored, or its attempt failed. Every state change goes through the storage contract
(`db.lifecycle`); `orchestrator.jobs.JobRunner` decides when.

The submissions of one batch are marked running in one transaction, and the outcomes one wait
returns are stored in one transaction, each in a savepoint of its own: an outcome that fails to
store (a training without a model, a remake that made another model, an artifact the disk
refuses) rolls back only itself, and the others commit (docs/DESIGN-NOTES.md, "One commit per
wait").

A job is read from its row once, as a `TrackedJob` (its typed `JobSpec`, never the JSON dict),
and the runner keeps that one record while the job is queued or in flight.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Collection, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from functools import partial
from pathlib import Path
from typing import Any, cast

from sqlalchemy import Engine, Table, bindparam, exc, func, insert, select, update
from sqlalchemy.orm import Session

from db import lifecycle
from db import repository as repo
from db.engine import session_scope
from db.models import Job, Model, utcnow
from db.states import REFERENCE_POOL_KINDS, EpisodePurpose, JobKind, JobState, ModelOrigin
from orchestrator.artifacts import (
    ArtifactDamagedError,
    content_path,
    locate_artifact,
    read_any_artifact,
    read_artifact,
    write_artifact,
)
from orchestrator.config import ExperimentConfig
from orchestrator.features import FeatureStore, FloatArray
from orchestrator.seeding import eval_seeds, report_seeds
from workers.numerics import difference as numerics_difference
from workers.outcome import TaskOutcome
from workers.rollout import EpisodeRecord
from workers.specs import JobSpec

TRAINED_ORIGIN = {
    JobKind.POOL: ModelOrigin.POOL,
    JobKind.CANDIDATE: ModelOrigin.CANDIDATE,
    JobKind.FINAL: ModelOrigin.FINAL,
}
"""The origin of a model a training job of each kind makes."""


@dataclass(frozen=True)
class TrackedJob:
    """One queued or in-flight job, as the runner knows it: read from its row once."""

    job_id: int
    kind: JobKind
    slot: int
    iteration: int
    seed: int
    spec: JobSpec
    training_key: str | None
    remake: bool
    """it made its model already (it is done, or was, until this remake's attempt failed) and
    trains again to remake the model's damaged artifact"""

    @property
    def evaluates(self) -> bool:
        """It only evaluates its parent model (`JobSpec(train=None)`; its kind's `trains` says
        the same, which `add_jobs` checked): a report, a selection round, or an `sb3`
        demonstrator's selection episodes; it trains nothing."""
        return not self.kind.trains

    @property
    def purpose(self) -> EpisodePurpose:
        return episode_purpose(self.kind)

    @property
    def label(self) -> str:
        """How people see it in progress bars and messages."""
        if self.kind in REFERENCE_POOL_KINDS:
            return f"{'novice' if self.kind == JobKind.POOL else 'demonstrator'} {self.slot}"
        if self.kind.held_out:
            what = "pool" if self.kind == JobKind.POOL_REPORT else f"t={self.iteration}"
            return f"report ({what}): model {self.spec.parent_model_id} #{self.slot}"
        if self.kind == JobKind.FINAL:
            return f"final retraining #{self.slot}"
        if self.kind == JobKind.SELECTION:
            return f"t={self.iteration} selection: model {self.spec.parent_model_id} #{self.slot}"
        return f"t={self.iteration} seed #{self.slot}"

    @classmethod
    def of(cls, job: Job) -> TrackedJob:
        spec = JobSpec.from_json(job.spec)
        return cls(
            job_id=job.id,
            kind=job.kind,
            slot=job.slot,
            iteration=job.iteration,
            seed=job.seed,
            spec=spec,
            training_key=job.training_key,
            remake=job.model_id is not None and spec.train is not None,
        )


class OutcomeWriter:
    """Writes what happens to the jobs of one run (module docstring)."""

    def __init__(
        self,
        engine: Engine,
        *,
        run_id: int,
        config: ExperimentConfig,
        storage: Path,
        features: FeatureStore,
        log: logging.Logger,
        warn: Callable[[str], None],
        numerics: Mapping[str, str] | None = None,
    ) -> None:
        """`warn`: a one-line warning for the run's log and for people. `numerics`: this
        process's numeric path (`workers.numerics.path`); a training reused from a run created
        on another path is warned about, once per such run."""
        self.engine = engine
        self.run_id = run_id
        self.config = config
        self.storage = storage
        self.features = features
        self.log = log
        self.warn = warn
        self.numerics = numerics
        self._paths_checked: set[int] = {run_id}  # runs whose numeric path was compared

    def load(self, job_ids: Sequence[int]) -> tuple[list[TrackedJob], list[int]]:
        """The jobs `job_ids`, and the done trainings that made the models they start from or
        evaluate where the model's artifact is missing or does not match its hash, at its
        recorded path, in this run's storage (`artifacts.locate_artifact`) and in every other
        stored copy of it (copied into this run's storage; found anywhere, the recorded path
        follows): each of those must train again first, which remakes the same
        artifact (`store`). Raises `ArtifactDamagedError` for a damaged artifact that no
        training made (an `sb3` demonstrator's)."""
        remakes = []
        with session_scope(self.engine) as session:
            tracked = [TrackedJob.of(job) for job in repo.jobs_by_id(session, job_ids)]
            parents = {t.spec.parent_model_id for t in tracked} - {None}
            for model in (repo.get_model(session, m) for m in sorted(p for p in parents if p)):
                if (maker_id := _remake_of(session, model, self.storage, self.log)) is not None:
                    remakes.append(maker_id)
        return tracked, remakes

    def reusable(self, keys: Collection[str]) -> dict[str, int]:
        """Per training key, the first done job with it (`db.lifecycle.reusable_jobs`)."""
        with session_scope(self.engine) as session:
            return lifecycle.reusable_jobs(session, keys)

    def artifact(self, model_id: int) -> bytes:
        """Model `model_id`'s artifact, its hash checked."""
        with session_scope(self.engine) as session:
            model = repo.get_model(session, model_id)
            return read_artifact(Path(model.artifact_path), model.artifact_hash)

    def started(self, submitted: Sequence[tuple[TrackedJob, str]]) -> None:
        """Jobs submitted, each as its task id: running, in one transaction."""
        task_ids = {job.job_id: task_id for job, task_id in submitted}
        if len(task_ids) != len(submitted):
            raise repo.StoredStateError(f"a job submitted twice in one batch: {submitted}")
        with session_scope(self.engine) as session:
            lifecycle.start_jobs(session, task_ids)

    def reuse(self, job: TrackedJob, done_id: int) -> bool:
        """Store what job `done_id` (done before, in this or another run, with the same
        training key) produced, as `job`'s: a training's model and selection episodes, an
        evaluation's episodes. False (it must run) when a training's artifact is gone or
        damaged."""
        with session_scope(self.engine) as session:
            row, done = repo.get_job(session, job.job_id), repo.get_job(session, done_id)
            if done.model_id is None:
                raise repo.StoredStateError(f"job {done.id} is done without a model")
            self._check_path(session, done)
            model_done = repo.get_model(session, done.model_id)
            if job.evaluates:
                target = repo.get_model(session, _parent_id(job))
                copies = repo.episode_copies(
                    session, model_done.id, target.id, purpose=episode_purpose(done.kind),
                    seeds=job.spec.eval_seeds,
                )  # fmt: skip
                repo.add_episodes(session, [{**row, "purpose": job.purpose} for row in copies])
                self._settle(session, row, job, target, reused_job_id=done.id)
            else:
                # Any stored copy of the same bytes will do: the first done job's run may be
                # gone from this storage while a later run that reused it is not.
                try:
                    data = _any_stored_copy(session, model_done.artifact_hash)
                except ArtifactDamagedError as err:  # every copy gone, or no longer its hash
                    self.log.warning("job %s trains: its earlier artifact: %s", job.job_id, err)
                    return False
                path = write_artifact(self.storage, data, model_done.artifact_hash)
                model = self._add_model(
                    session, job, timesteps=model_done.timesteps, digest=model_done.artifact_hash,
                    path=path,
                )  # fmt: skip
                copies = repo.episode_copies(
                    session, model_done.id, model.id, purpose=EpisodePurpose.SELECTION
                )
                written = repo.add_model_episodes(session, copies)
                self._settle(session, row, job, model, written, reused_job_id=done.id)
        self.log.info("job %s reused job %s", job.job_id, done_id)
        return True

    def store(self, outcomes: Sequence[tuple[TrackedJob, TaskOutcome]]) -> StoredOutcomes:
        """Store the outcomes of one wait in one transaction, each in a savepoint (module
        docstring). Returns the new state of each stored job (`done`, `pending` for a retry, or
        `failed`) and the first error of those that were not stored, which the caller raises
        once it has settled the others; a failed commit raises and stores none."""
        states: dict[int, JobState] = {}
        errors: list[Exception] = []
        paths: dict[int, Path | None] = {}  # the artifacts, written before the transaction
        for job, outcome in outcomes:
            with _kept_apart(self.log, job, errors):
                paths[job.job_id] = _written_artifact(self.storage, outcome)
        with session_scope(self.engine) as session:
            trained = [
                _Trained(job, outcome, path)
                for job, outcome in outcomes
                if (path := paths.get(job.job_id)) is not None
                and not job.evaluates
                and not job.remake
            ]
            bulk = {t.job.job_id for t in trained}
            apart = [(j, o) for j, o in outcomes if j.job_id in paths and j.job_id not in bulk]
            one_by_one = partial(self._store_each, session, paths, states, errors)
            one_by_one(apart)
            normalised: dict[int, FloatArray] = {}
            if trained:
                try:
                    with session.begin_nested():
                        new, arrays = _store_new_models(
                            session, trained, self.run_id, self.features
                        )
                    states.update(new)
                    normalised = arrays  # their savepoint is released
                except Exception as err:  # one of them: find it, keeping the others
                    if _database_error(err):
                        raise
                    failed_before = len(errors)
                    one_by_one([(t.job, t.outcome) for t in trained])
                    if len(errors) == failed_before:  # no outcome's fault: the batched path's
                        self.log.warning(
                            "storing %d outcomes in one batch failed (%r), each alone did not",
                            len(trained), err,
                        )  # fmt: skip
        self.features.remember(normalised)  # committed: `normalised` need not read them back
        return StoredOutcomes(states, errors[0] if errors else None)

    def _store_each(
        self,
        session: Session,
        paths: Mapping[int, Path | None],
        states: dict[int, JobState],
        errors: list[Exception],
        outcomes: Sequence[tuple[TrackedJob, TaskOutcome]],
    ) -> None:
        """`outcomes` one by one, each in a savepoint of its own (`_store_apart`), their rows
        read in one query."""
        rows = _rows(session, [job.job_id for job, _ in outcomes])
        for job, outcome in outcomes:
            row, path = rows[job.job_id], paths[job.job_id]
            one = partial(self._store, session, row, job, outcome, path)
            _store_apart(session, self.log, job, one, states, errors)

    def _store(
        self, session: Session, row: Job, job: TrackedJob, outcome: TaskOutcome, path: Path | None
    ) -> JobState:
        """One outcome, its model's artifact already at `path` (None when it returned none)."""
        result = outcome.result
        _note_task(row, outcome)
        if result is None:
            self.log.warning("job %s attempt %s failed: %s", row.id, row.attempts, outcome.error)
            return lifecycle.fail_attempt(
                row,
                error=outcome.error,
                traceback=outcome.traceback,
                log_tail=outcome.log_tail,
                max_attempts=self.config.max_attempts,
            )
        if job.evaluates:
            evaluated = repo.get_model(session, _parent_id(job))
            rows = episode_rows(evaluated.id, result.episodes, self._seeds(job), job.purpose)
            repo.add_episodes(session, rows)
            self._settle(session, row, job, evaluated)
            return row.state
        if path is None or result.model_hash is None:
            raise repo.StoredStateError(f"job {row.id}: a training returned no model")
        if job.remake:
            made = repo.get_model(session, _made_id(row))
            return _remade(row, made, result.model_hash, path)
        model = self._add_model(
            session, job, timesteps=result.timesteps, digest=result.model_hash, path=path
        )
        rows = episode_rows(model.id, result.episodes, job.spec.eval_seeds)
        self._settle(session, row, job, model, repo.add_model_episodes(session, rows))
        return row.state

    def _seeds(self, job: TrackedJob) -> Sequence[int]:
        """The seeds an evaluation's episodes are numbered on: the run's report seeds for a
        report, its selection seeds (up to `selection.max_episodes`) otherwise."""
        if job.purpose == EpisodePurpose.REPORT:
            return report_seeds(self.config.seed, self.config.final_report_episodes)
        return eval_seeds(self.config.seed, self.config.selection_rule().max_episodes)

    def _check_path(self, session: Session, done: Job) -> None:
        """Warn, once per run, when `done` comes from a run created on another numeric path."""
        if self.numerics is None or done.run_id in self._paths_checked:
            return
        self._paths_checked.add(done.run_id)
        recorded = repo.get_run(session, done.run_id).versions.get("numerics")
        if change := numerics_difference(recorded, self.numerics):
            self.warn(
                f"run {self.run_id} reuses trainings of run {done.run_id}, which was created on "
                f"another numeric path ({change})"
            )

    def _add_model(
        self, session: Session, job: TrackedJob, *, timesteps: int, digest: str, path: Path
    ) -> Model:
        model = Model(**_model_row(self.run_id, job, timesteps=timesteps, digest=digest, path=path))
        session.add(model)
        session.flush()
        return model

    def _settle(
        self,
        session: Session,
        row: Job,
        job: TrackedJob,
        model: Model,
        written: Mapping[repo.EpisodeKey, repo.EpisodeTable] | None = None,
        *,
        reused_job_id: int | None = None,
    ) -> None:
        """The job is done with `model` (the one it trained, or the one it evaluated), whose
        episodes are stored (`written`: those of a new model, as written); a report changes no
        model's description; a selection round adds to the model's selection episodes, which the
        feature store then reads again."""
        if job.kind == JobKind.SELECTION:
            self.features.forget(model.id)
        if self.features.space.scales is not None and not job.kind.held_out:
            self.features.describe(session, model, written)
        lifecycle.settle_job(row, model_id=model.id, reused_job_id=reused_job_id)


def _remake_of(session: Session, model: Model, storage: Path, log: logging.Logger) -> int | None:
    """None when `model`'s artifact is whole at its recorded path or in the run's `storage`
    (`artifacts.locate_artifact`), or another run's copy of it is (copied into `storage`); the
    recorded path follows where it was found; else the done job
    that trains again to remake it, whatever is left of it removed. Raises
    `ArtifactDamagedError` for an artifact that no training made (an `sb3` demonstrator's)."""
    recorded = Path(model.artifact_path)
    try:
        _, found = locate_artifact(recorded, model.artifact_hash, storage)
    except ArtifactDamagedError as err:
        if (copied := _copied_from_another_run(session, model, storage)) is not None:
            log.info("model %s: its artifact copied from another run's to %s", model.id, copied)
            model.artifact_path = str(copied)
            return None
        maker = None if model.job_id is None else repo.get_job(session, model.job_id)
        if maker is None or not maker.kind.trains:
            raise ArtifactDamagedError(
                f"{err}; no training remakes model {model.id}: restore the file, then resume"
            ) from None
        log.warning("%s; job %s trains again to remake it", err, maker.id)
        # Neither may block the remade artifact's write (`write_artifact` keeps a file there).
        recorded.unlink(missing_ok=True)
        content_path(storage, model.artifact_hash).unlink(missing_ok=True)
        return maker.id
    if found != recorded:  # the storage folder moved: the recorded path follows
        log.info("model %s: its artifact is at %s", model.id, found)
        model.artifact_path = str(found)
    return None


def _any_stored_copy(session: Session, digest: str) -> bytes:
    """The artifact of content hash `digest` from the first whole copy of it that any model
    stored (in any run, its own path among them), the hash checked; `ArtifactDamagedError`
    when none is whole."""
    return read_any_artifact(map(Path, repo.artifact_paths(session, digest)), digest)


def _copied_from_another_run(session: Session, model: Model, storage: Path) -> Path | None:
    """`model`'s artifact written into `storage` from a whole copy that another model of the
    same hash holds (a run that reused or remade it), or None where none does."""
    try:
        data = _any_stored_copy(session, model.artifact_hash)
    except ArtifactDamagedError:
        return None
    content_path(storage, model.artifact_hash).unlink(missing_ok=True)  # a damaged one there
    return write_artifact(storage, data, model.artifact_hash)


@dataclass(frozen=True)
class _Trained:
    """An outcome that made a new model, its artifact written at `path`."""

    job: TrackedJob
    outcome: TaskOutcome
    path: Path


@dataclass(frozen=True)
class StoredOutcomes:
    """What `OutcomeWriter.store` committed of one wait's outcomes."""

    states: Mapping[int, JobState]
    """job id -> its new state, for each outcome stored"""
    error: Exception | None
    """the first error of an outcome that was not stored (its job's state is as it was)"""


def _rows(session: Session, job_ids: Sequence[int]) -> dict[int, Job]:
    """The rows of jobs whose state changes, by id (their specs are known: `TrackedJob`)."""
    if not job_ids:
        return {}
    return {job.id: job for job in repo.jobs_by_id(session, job_ids, specs=False)}


def _written_artifact(storage: Path, outcome: TaskOutcome) -> Path | None:
    """The outcome's model artifact written under `storage` (content-addressed), if it has one."""
    result = outcome.result
    if result is None or result.model is None or result.model_hash is None:
        return None
    return write_artifact(storage, result.model, result.model_hash)


def _remade(row: Job, model: Model, digest: str, path: Path) -> JobState:
    """A done job trained again has remade its model's artifact at `path`, if it made the
    same model: the job is done again, its model and episodes as they were."""
    if digest != model.artifact_hash:
        raise ArtifactDamagedError(
            f"job {row.id} trained again made model hash {digest[:12]}, not model "
            f"{model.id}'s {model.artifact_hash[:12]} (another software stack?): restore "
            f"{model.artifact_path}, then resume"
        )
    model.artifact_path = str(path)
    lifecycle.settle_job(row, model_id=model.id)
    return row.state


# The statements of `_store_new_models`, built once (docs/DESIGN-NOTES.md, "Hot statements are
# built once"), in Core on the table: the ORM's bulk INSERT and UPDATE cost several times more.
_MODELS = cast(Table, Model.__table__)
_LAST_MODEL = select(func.max(_MODELS.c.id))
_NEW_MODEL = insert(_MODELS)
_MODELS_MADE = select(_MODELS.c.job_id, _MODELS.c.id).where(
    _MODELS.c.id > bindparam("after"), _MODELS.c.job_id.in_(bindparam("jobs", expanding=True))
)
_DESCRIBED = (
    update(_MODELS)
    .where(_MODELS.c.id == bindparam("model_id"))
    .values(features=bindparam("features"), return_mean=bindparam("return_mean"))
)


def _store_new_models(
    session: Session, trained: Sequence[_Trained], run_id: int, features: FeatureStore
) -> tuple[dict[int, JobState], dict[int, FloatArray]]:
    """The new models of several trainings, their episodes and descriptions, in a few
    statements for them all (the hot path of a stage: docs/BENCHMARKS.md, "Scale"); returns
    each job's new state and, once the scales are known, each model's normalised features."""
    values, job_ids = [], [one.job.job_id for one in trained]
    for one in trained:
        result = one.outcome.result
        if result is None or result.model_hash is None:
            raise repo.StoredStateError(f"job {one.job.job_id}: a training made no model")
        values.append(
            _model_row(
                run_id, one.job, timesteps=result.timesteps, digest=result.model_hash, path=one.path
            )
        )
    # One executemany, then the ids by job: a RETURNING in parameter order would make
    # SQLite insert row by row. No other model is any of these jobs' (none is done).
    connection = session.connection()
    before = connection.scalar(_LAST_MODEL) or 0  # models.job_id has no index
    connection.execute(_NEW_MODEL, values)
    found = [
        (job_id, model_id)
        for job_id, model_id in connection.execute(_MODELS_MADE, {"after": before, "jobs": job_ids})
    ]  # not `.tuples()`: deprecated in SQLAlchemy 2.1, and its warning costs more than the rows
    made: dict[int | None, int] = dict(found)
    if len(found) != len(trained) or len(made) != len(trained):
        raise repo.StoredStateError(f"jobs {sorted(job_ids)} made {len(found)} models")
    model_ids = [made[one.job.job_id] for one in trained]
    episodes = [
        row
        for one, model_id in zip(trained, model_ids, strict=True)
        if one.outcome.result is not None
        for row in episode_rows(model_id, one.outcome.result.episodes, one.job.spec.eval_seeds)
    ]
    written = repo.add_model_episodes(session, episodes)
    normalised = {}
    if features.space.scales is not None:
        described = []
        for model_id in model_ids:
            table = features.selection_episodes(session, model_id, written)
            normalised[model_id], mean, return_mean = features.description(table)
            described.append({"model_id": model_id, "features": mean, "return_mean": return_mean})
        connection.execute(_DESCRIBED, described)
    models = {one.job.job_id: model_id for one, model_id in zip(trained, model_ids, strict=True)}
    attempts = {one.job.job_id: _attempt_columns(one.outcome) for one in trained}
    lifecycle.settle_jobs(session, models, attempts=attempts)
    return dict.fromkeys(models, JobState.DONE), normalised


def _model_row(
    run_id: int, job: TrackedJob, *, timesteps: int, digest: str, path: Path
) -> dict[str, Any]:
    """The `models` row of the model training job `job` made (or took from a reused job)."""
    train = job.spec.train
    if train is None:
        raise repo.StoredStateError(f"job {job.job_id} trains nothing: it makes no model")
    return {
        "run_id": run_id,
        "job_id": job.job_id,
        "origin": TRAINED_ORIGIN[job.kind],
        "parent_id": job.spec.parent_model_id,
        "algo": train.algo,
        "env_id": train.env_id,
        "weights": dict(train.weights),
        "seed": job.seed,
        "timesteps": timesteps,
        "artifact_hash": digest,
        "artifact_path": str(path),
    }


def _attempt_columns(outcome: TaskOutcome) -> dict[str, Any]:
    """Where and when the outcome's task ran, and what its result took: the job's columns of
    `db.lifecycle.ATTEMPT_COLUMNS` (its `RESULT_COLUMNS` None when there is no result)."""
    result = outcome.result
    return {
        "host": outcome.host,
        "node_id": outcome.node_id,
        "finished_at": utcnow(),
        "worker_started_at": _utc(outcome.started_at),
        "worker_finished_at": _utc(outcome.finished_at),
        "train_seconds": None if result is None else result.train_seconds,
        "eval_seconds": None if result is None else result.eval_seconds,
        "resumed_from": None if result is None else result.resumed_from,
    }


def _note_task(row: Job, outcome: TaskOutcome) -> None:
    """The outcome's attempt columns on its job's row (`_attempt_columns`); a failed attempt
    leaves those of the result as they were."""
    for name, value in _attempt_columns(outcome).items():
        if outcome.result is not None or name not in lifecycle.RESULT_COLUMNS:
            setattr(row, name, value)


@contextmanager
def _kept_apart(log: logging.Logger, job: TrackedJob, errors: list[Exception]) -> Iterator[None]:
    """What goes wrong with one outcome is noted in `errors` (the caller raises the first)
    and stops only that outcome; a database error stops the transaction."""
    try:
        yield
    except Exception as err:
        if _database_error(err):
            raise
        log.warning("job %s: its outcome was not stored: %s", job.job_id, err)
        errors.append(err)


def _store_apart(
    session: Session,
    log: logging.Logger,
    job: TrackedJob,
    store: Callable[[], JobState],
    states: dict[int, JobState],
    errors: list[Exception],
) -> None:
    """`store()` one outcome in a savepoint of its own (`_kept_apart`); its job's new state is
    noted in `states` once the savepoint is released (its statements are flushed there)."""
    with _kept_apart(log, job, errors):
        with session.begin_nested():
            state = store()
        states[job.job_id] = state


def _database_error(err: Exception) -> bool:
    """The database's error, not one outcome's: the connection or the transaction is gone, and
    nothing more can be stored in it (a constraint or a value one row breaks is the row's)."""
    gone = (exc.OperationalError, exc.InterfaceError, exc.InternalError, exc.PendingRollbackError)
    return isinstance(err, gone) or (isinstance(err, exc.DBAPIError) and err.connection_invalidated)


def episode_purpose(kind: JobKind) -> EpisodePurpose:
    """Which episodes a job of `kind` yields: a report's are held out, any other's are the
    selection episodes every decision reads."""
    return EpisodePurpose.REPORT if kind.held_out else EpisodePurpose.SELECTION


def _made_id(row: Job) -> int:
    if row.model_id is None:
        raise repo.StoredStateError(f"job {row.id} is done without a model")
    return row.model_id


def _parent_id(job: TrackedJob) -> int:
    if job.spec.parent_model_id is None:
        raise repo.StoredStateError(f"job {job.job_id} evaluates no model")
    return job.spec.parent_model_id


def episode_rows(
    model_id: int,
    episodes: Sequence[EpisodeRecord],
    seeds: Sequence[int],
    purpose: EpisodePurpose = EpisodePurpose.SELECTION,
) -> list[dict[str, Any]]:
    """Episode rows of a model; `seed_index` is the seed's position in `seeds` (the run's
    selection seeds, or its report seeds)."""
    index = {seed: i for i, seed in enumerate(seeds)}
    return [
        {
            "model_id": model_id,
            "purpose": purpose,
            "env_id": e.env_id,
            "seed": e.seed,
            "seed_index": index.get(e.seed, -1),
            "length": e.length,
            "horizon": e.horizon,
            "env_return": e.env_return,
            "outcome": e.outcome,
            "costs": dict(e.costs),
        }
        for e in episodes
    ]


def _utc(epoch: float) -> datetime:
    """A worker's epoch seconds as the naive UTC the database holds (`db.models.utcnow`)."""
    return datetime.fromtimestamp(epoch, UTC).replace(tzinfo=None)

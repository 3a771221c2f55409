"""The job lifecycle: make a stage's jobs, then run them (reuse, submit, store each outcome).

A job is `pending -> running -> done | failed` (`db.states.JobState`). `new_jobs` writes a
stage's jobs with their specs (`workers.specs.JobSpec.to_json`) and identity keys; `JobRunner`
takes each open job and either reuses the same training done before (`reuse_trainings`) or
submits it to the dispatcher, then stores every outcome as it arrives, in one transaction each,
retrying a failed attempt while attempts are left.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Protocol

from sqlalchemy import Engine
from sqlalchemy.orm import Session

from db import repository as repo
from db.engine import session_scope
from db.models import Job, Model, utcnow
from db.states import EpisodePurpose, JobKind, JobState, ModelOrigin
from orchestrator.artifacts import ArtifactDamagedError, read_artifact, write_artifact
from orchestrator.config import ExperimentConfig
from orchestrator.failpoints import failpoint
from orchestrator.features import FeatureStore
from orchestrator.progress import Reporter
from orchestrator.seeding import derive_seed, eval_seeds, report_seeds
from workers.envs import adapter_for
from workers.numerics import difference as numerics_difference
from workers.specs import JobSpec, TrainSpec
from workers.training import EpisodeRecord, TaskOutcome


class Dispatcher(Protocol):
    """What the coordinator needs from an executor (`orchestrator.dispatcher.RayDispatcher`)."""

    workers: int

    @property
    def in_flight(self) -> int: ...

    def share(self, model_id: int, data: bytes) -> object:
        """An opaque handle to `data` that `submit` passes to every job warm-starting from it."""

    def submit(self, key: int, spec: JobSpec, parent: object | None) -> str: ...

    def wait(self, timeout: float) -> list[TaskOutcome]: ...

    def progress(self) -> dict[int, tuple[int, int, float]]: ...

    def cancel_all(self) -> Sequence[int]: ...


# Making jobs -------------------------------------------------------------------------------------


def train_weights(config: ExperimentConfig, w: Mapping[str, float]) -> dict[str, float]:
    """The reward weights of ALGORITHM.md section 2: w_k on F, u_k (default 1) elsewhere."""
    components = adapter_for(config.env_id).components
    return {
        c: float(w[c]) if c in w else float(config.fixed_weights.get(c, 1.0)) for c in components
    }


def new_jobs(
    session: Session,
    config: ExperimentConfig,
    *,
    run_id: int,
    kind: JobKind,
    iteration: int,
    weights: Sequence[Mapping[str, float]],
    timesteps: Sequence[int],
    parent: Model | None,
) -> None:
    """Add one stage's jobs, slot i training under `weights[i]` for `timesteps[i]` with the seed
    derived for (kind, iteration, slot) (`orchestrator.seeding`)."""
    for slot, (w, steps) in enumerate(zip(weights, timesteps, strict=True)):
        path = ("pool", slot) if kind == JobKind.POOL else ("candidate", iteration, slot)
        seed = derive_seed(config.seed, *path)
        spec = JobSpec(
            train=TrainSpec(
                env_id=config.env_id,
                weights=w,
                seed=seed,
                timesteps=steps,
                algo=config.algo,
                hyperparams=config.hyperparams,
                checkpoint_every=config.checkpoint_every,  # where: per attempt, at dispatch
            ),
            eval_seeds=eval_seeds(config.seed, config.eval_episodes),
            eval_env_ids=tuple(config.extra_eval_envs),
            parent_model_id=None if parent is None else parent.id,
        )
        session.add(
            Job(
                run_id=run_id,
                kind=kind,
                iteration=iteration,
                slot=slot,
                seed=seed,
                spec=spec.to_json(),
                training_key=spec.key(None if parent is None else parent.artifact_hash),
            )
        )


def new_report_jobs(
    session: Session,
    config: ExperimentConfig,
    *,
    run_id: int,
    iteration: int,
    models: Sequence[Model],
    episodes: slice,
    first_slot: int = 0,
) -> int:
    """Add report jobs (ALGORITHM.md section 7.1): each model evaluated on the run's report
    seeds `[episodes]`, on its env and the extra evaluation envs, in jobs of at most
    `REPORT_CHUNK` episodes numbered from `first_slot` (so that a report left running when a
    stage's trainings are done holds a worker only briefly into the next stage, and the final
    report uses every worker). Returns the next free slot."""
    seeds = report_seeds(config.seed, config.final_report_episodes)[episodes]
    slot = first_slot
    for model in models:
        for start in range(0, len(seeds), REPORT_CHUNK):
            new_evaluation_jobs(
                session,
                config,
                run_id=run_id,
                kind=JobKind.REPORT,
                iteration=iteration,
                models={slot: model},
                seeds=seeds[start : start + REPORT_CHUNK],
            )
            slot += 1
    return slot


REPORT_CHUNK = 20
"""Report episodes per report job."""


def new_evaluation_jobs(
    session: Session,
    config: ExperimentConfig,
    *,
    run_id: int,
    kind: JobKind,
    iteration: int,
    models: Mapping[int, Model],
    seeds: Sequence[int],
) -> None:
    """Add evaluation-only jobs (`JobSpec(train=None)`): model `models[slot]` evaluated as it is
    on `seeds`, on its env and the extra evaluation envs. Kind `report`: held-out report seeds;
    kind `pool_init`: an `sb3` demonstrator of R on the run's selection seeds."""
    if not seeds:
        return
    for slot, model in models.items():
        spec = JobSpec(
            train=None,
            env_id=config.env_id,
            eval_seeds=tuple(seeds),
            eval_env_ids=tuple(config.extra_eval_envs),
            parent_model_id=model.id,
        )
        session.add(
            Job(
                run_id=run_id,
                kind=kind,
                iteration=iteration,
                slot=slot,
                seed=seeds[0],
                spec=spec.to_json(),
                training_key=spec.key(model.artifact_hash),
            )
        )


def evaluation_purpose(kind: JobKind) -> EpisodePurpose:
    """Which episodes an evaluation-only job of `kind` yields: a report job's are held out, a
    pool job's (an `sb3` demonstrator's) are its selection episodes."""
    return EpisodePurpose.REPORT if kind == JobKind.REPORT else EpisodePurpose.SELECTION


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


def job_label(job: Job) -> str:
    """How people see a job in progress bars and messages."""
    if job.kind == JobKind.POOL:
        return f"{'demonstrator' if evaluates(job) else 'novice'} {job.slot}"
    if job.kind == JobKind.REPORT:
        what = "pool" if job.iteration < 0 else f"t={job.iteration}"
        return f"report ({what}): model {job.spec['parent_model_id']} #{job.slot}"
    return f"t={job.iteration} seed #{job.slot}"


def evaluates(job: Job) -> bool:
    """The job only evaluates its parent model (`JobSpec(train=None)`): a report, or an `sb3`
    demonstrator's selection episodes."""
    return bool(job.spec.get("evaluate_only"))


# Running jobs ------------------------------------------------------------------------------------


class JobRunner:
    """Runs the open jobs of one stage to a settled state (`done` or `failed`)."""

    def __init__(
        self,
        engine: Engine,
        *,
        run_id: int,
        config: ExperimentConfig,
        storage: Path,
        tensorboard_dir: Path | None,
        dispatcher: Dispatcher,
        reporter: Reporter,
        features: FeatureStore,
        poll_interval: float,
        heartbeat: Callable[[], None],
        log: logging.Logger,
        numerics: Mapping[str, str] | None = None,
    ) -> None:
        """`numerics`: this process's numeric path (`workers.numerics.path`); a training reused
        from a run created on another path is warned about, once per such run."""
        self.engine = engine
        self.run_id = run_id
        self.config = config
        self.storage = storage
        self.tensorboard_dir = tensorboard_dir
        self.dispatcher = dispatcher
        self.reporter = reporter
        self.features = features
        self.poll_interval = poll_interval
        self.heartbeat = heartbeat
        self.log = log
        self.numerics = numerics
        self._paths_checked: set[int] = {run_id}  # runs whose numeric path was compared
        # What is queued or in flight, across stages (background reports outlive a stage).
        self._queue_first: deque[int] = deque()
        self._queue_later: deque[int] = deque()
        self._known: set[int] = set()
        self._labels: dict[int, str] = {}
        self._kinds: dict[int, JobKind] = {}
        self._keys: dict[int, str] = {}  # the training keys of the jobs known (0002 on)
        self._last_shared: tuple[int, object] | None = None  # model id, dispatcher handle

    def run(self, job_ids: Sequence[int], *, background: Sequence[int] = ()) -> None:
        """Run `job_ids` until each is settled, keeping at most `workers` tasks in flight.

        `background` jobs (held-out reports) are queued behind them and use the workers they
        leave free; those still queued or in flight when `job_ids` are settled go on into the
        next call, so reports overlap the next stage's training instead of delaying it.
        The done trainings whose models they need but whose artifacts are damaged run first
        (`_remakes`)."""
        if remakes := self._remakes([j for j in (*job_ids, *background) if j not in self._known]):
            self.run(remakes)
        waiting = set(job_ids)
        self._queue_first.extend(j for j in job_ids if j not in self._known)
        self._queue_later.extend(j for j in background if j not in self._known)
        self._known.update(job_ids, background)
        dispatcher = self.dispatcher
        while waiting:
            self._fill(waiting)
            for outcome in dispatcher.wait(self.poll_interval):
                state = self._store(outcome)
                label = self._labels.pop(outcome.key)
                if state == JobState.DONE:
                    self._settled(outcome.key, label, waiting, ok=True)
                    continue
                retry = state == JobState.PENDING
                message = f"{outcome.error} ({'retrying' if retry else 'giving up'})"
                if retry:
                    self.reporter.job_finished(outcome.key, label, ok=False, message=message)
                    report = self._kinds.get(outcome.key) == JobKind.REPORT
                    (self._queue_later if report else self._queue_first).append(outcome.key)
                else:
                    self._settled(outcome.key, label, waiting, ok=False, message=message)
            for key, (done, total, _) in dispatcher.progress().items():
                if key in self._labels:
                    self.reporter.job_progress(key, self._labels[key], done, total)
            self.heartbeat()

    def _fill(self, waiting: set[int]) -> None:
        """Reuse or submit queued jobs until every worker is busy or nothing is queued, looking
        up the earlier trainings of as many jobs as there are free workers in one query."""
        dispatcher = self.dispatcher
        while (free := dispatcher.workers - dispatcher.in_flight) > 0 and (
            batch := self._take(free)
        ):
            found = self._finished(batch) if self.config.reuse_trainings else {}
            for job_id in batch:
                label, reused = self._start(job_id, found)
                if not reused:
                    self._labels[job_id] = label
                    continue
                # The first done job of its key for the jobs after it if older than the one it
                # reused, as a lookup of their own would find.
                key = self._keys[job_id]
                found[key] = min(found[key], job_id)
                self._settled(job_id, f"{label} (reused)", waiting, ok=True)

    def _take(self, count: int) -> list[int]:
        """Up to `count` queued jobs, first those of the stage, then the background ones."""
        taken: list[int] = []
        for queue in (self._queue_first, self._queue_later):
            while queue and len(taken) < count:
                taken.append(queue.popleft())
        return taken

    def _finished(self, job_ids: Sequence[int]) -> dict[str, int]:
        """Per training key of `job_ids`, the first done job with it (`repo.finished_jobs`)."""
        keys = {self._keys[j] for j in job_ids if j in self._keys}
        if not keys:
            return {}
        with session_scope(self.engine) as session:
            return repo.finished_jobs(session, keys)

    def _settled(
        self, job_id: int, label: str, waiting: set[int], *, ok: bool, message: str = ""
    ) -> None:
        self._known.discard(job_id)
        self._keys.pop(job_id, None)
        waiting.discard(job_id)
        self.reporter.job_finished(job_id, label, ok=ok, message=message)
        if ok:
            failpoint(f"{self._kinds.pop(job_id, 'job')}_job_stored")

    def _start(self, job_id: int, found: Mapping[str, int]) -> tuple[str, bool]:
        """Store what the same job done before (`found`, by training key) produced as this
        job's, or else submit it, in one transaction. Returns the job's label and whether it
        was reused."""
        with session_scope(self.engine) as session:
            job = repo.get_job(session, job_id)
            self._kinds[job_id] = job.kind
            done_id = None if job.training_key is None else found.get(job.training_key)
            # A remake (`_remakes`) is done already: it trains again to remake its artifact.
            if done_id is not None and job.model_id is None and self._reuse(session, job, done_id):
                return job_label(job), True
            self._submit(session, job)
            return job_label(job), False

    def _submit(self, session: Session, job: Job) -> None:
        parent_id = job.spec["parent_model_id"]
        parent_ref = None if parent_id is None else self._shared(session, parent_id)
        checkpoints = self.storage / "checkpoints" / f"job-{job.id}"
        logs = None
        if self.tensorboard_dir is not None:
            logs = str(self.tensorboard_dir / f"job-{job.id}")
        spec = JobSpec.from_json(job.spec, checkpoint_dir=str(checkpoints), tensorboard_dir=logs)
        task_id = self.dispatcher.submit(job.id, spec, parent_ref)
        if job.model_id is None:  # a remake (`_remakes`) stays done: its model is kept
            job.state = JobState.RUNNING
        job.attempts += 1
        job.started_at, job.ray_task_id = utcnow(), task_id

    def _shared(self, session: Session, model_id: int) -> object:
        """The dispatcher's handle to model `model_id`'s artifact, read and its hash checked
        only when it is not the last one shared: an iteration's candidates all start from one
        parent, and a model's report jobs are queued one after another (a read and a check
        took 20 to 29 ms a submission)."""
        if self._last_shared is None or self._last_shared[0] != model_id:
            model = repo.get_model(session, model_id)
            data = read_artifact(Path(model.artifact_path), model.artifact_hash)
            self._last_shared = model_id, self.dispatcher.share(model_id, data)
        return self._last_shared[1]

    def _remakes(self, job_ids: Sequence[int]) -> list[int]:
        """The done trainings that made the models the new jobs `job_ids` start from or
        evaluate, where the model's artifact is missing or does not match its hash: each is
        trained again, which remakes the same artifact (`_store`). Raises
        `ArtifactDamagedError` for a damaged artifact that no training made (an `sb3`
        demonstrator's). The jobs' training keys (what `_fill` looks up) are noted on the way:
        the jobs are loaded once, here."""
        remakes = []
        with session_scope(self.engine) as session:
            jobs = repo.jobs_by_id(session, job_ids)
            self._keys.update((j.id, j.training_key) for j in jobs if j.training_key is not None)
            parents = {job.spec["parent_model_id"] for job in jobs}
            for model in (repo.get_model(session, m) for m in sorted(parents - {None})):
                try:
                    read_artifact(Path(model.artifact_path), model.artifact_hash)
                except ArtifactDamagedError as err:
                    maker = None if model.job_id is None else repo.get_job(session, model.job_id)
                    if maker is None or evaluates(maker):
                        raise ArtifactDamagedError(
                            f"{err}; no training remakes model {model.id}: restore the file, "
                            "then resume"
                        ) from None
                    self.log.warning("%s; job %s trains again to remake it", err, maker.id)
                    Path(model.artifact_path).unlink(missing_ok=True)
                    remakes.append(maker.id)
        return remakes

    def _reuse(self, session: Session, job: Job, done_id: int) -> bool:
        """Store what job `done_id` (done before, in this or another run, with the same
        training key) produced, as `job`'s: a training's model and selection episodes, a
        report's episodes. False (it must run) when a training's artifact is gone or
        damaged."""
        done = repo.get_job(session, done_id)
        if done.model_id is None:
            raise repo.StoredStateError(f"job {done.id} is done without a model")
        self._check_path(session, done)
        model_done = repo.get_model(session, done.model_id)
        if evaluates(job):
            target = repo.get_model(session, job.spec["parent_model_id"])
            purpose = evaluation_purpose(job.kind)
            copies = repo.episode_copies(
                session,
                model_done.id,
                target.id,
                purpose=evaluation_purpose(done.kind),
                seeds=job.spec["eval_seeds"],
            )
            repo.add_episodes(session, [{**row, "purpose": purpose} for row in copies])
            self._settle(session, job, target)
        else:
            try:
                data = read_artifact(Path(model_done.artifact_path), model_done.artifact_hash)
            except Exception as err:  # gone, undecodable or no longer matching its hash
                self.log.warning("job %s trains: its earlier artifact: %s", job.id, err)
                return False
            path = write_artifact(self.storage, data, model_done.artifact_hash)
            model = self._add_model(
                session,
                job,
                timesteps=model_done.timesteps,
                digest=model_done.artifact_hash,
                path=path,
            )
            copies = repo.episode_copies(
                session, model_done.id, model.id, purpose=EpisodePurpose.SELECTION
            )
            self._settle(session, job, model, repo.add_model_episodes(session, copies))
        job.reused_job_id = done.id
        job.started_at = job.finished_at = utcnow()
        job.train_seconds = job.eval_seconds = 0.0
        self.log.info("job %s reused job %s", job.id, done.id)
        return True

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

    def warn(self, text: str) -> None:
        """A warning for the run's log and for people (one line)."""
        self.log.warning(text)
        self.reporter.log(f"warning: {text}")

    def _store(self, outcome: TaskOutcome) -> JobState:
        """Store one task's outcome in one transaction; returns the job's new state (`done`,
        `pending` for a retry, or `failed`)."""
        result = outcome.result
        path = None
        if result is not None and result.model is not None and result.model_hash is not None:
            path = write_artifact(self.storage, result.model, result.model_hash)
        with session_scope(self.engine) as session:
            job = repo.get_job(session, outcome.key)
            job.host, job.node_id = outcome.host, outcome.node_id
            job.finished_at = utcnow()
            job.worker_started_at = _utc(outcome.started_at)
            job.worker_finished_at = _utc(outcome.finished_at)
            if result is None:
                job.error, job.traceback = outcome.error, outcome.traceback
                job.log_tail = outcome.log_tail
                out_of_attempts = job.attempts >= self.config.max_attempts
                job.state = JobState.FAILED if out_of_attempts else JobState.PENDING
                self.log.warning(
                    "job %s attempt %s failed: %s", job.id, job.attempts, outcome.error
                )
                return job.state
            job.train_seconds, job.eval_seconds = result.train_seconds, result.eval_seconds
            job.resumed_from = result.resumed_from
            if evaluates(job):
                evaluated = repo.get_model(session, job.spec["parent_model_id"])
                purpose = evaluation_purpose(job.kind)
                seeds = (
                    report_seeds(self.config.seed, self.config.final_report_episodes)
                    if purpose == EpisodePurpose.REPORT
                    else job.spec["eval_seeds"]
                )
                rows = episode_rows(evaluated.id, result.episodes, seeds, purpose)
                repo.add_episodes(session, rows)
                self._settle(session, job, evaluated)
                return job.state
            if path is None or result.model_hash is None:
                raise repo.StoredStateError(f"job {job.id}: a training returned no model")
            if job.model_id is not None:  # a remake (`_remakes`): the same model, its file again
                model = repo.get_model(session, job.model_id)
                return self._remade(job, model, result.model_hash, path)
            model = self._add_model(
                session, job, timesteps=result.timesteps, digest=result.model_hash, path=path
            )
            rows = episode_rows(model.id, result.episodes, job.spec["eval_seeds"])
            self._settle(session, job, model, repo.add_model_episodes(session, rows))
            return job.state

    def _remade(self, job: Job, model: Model, digest: str, path: Path) -> JobState:
        """A done job trained again has remade its model's artifact at `path`, if it made the
        same model: the job stays done, its model and episodes as they were."""
        if digest != model.artifact_hash:
            raise ArtifactDamagedError(
                f"job {job.id} trained again made model hash {digest[:12]}, not model "
                f"{model.id}'s {model.artifact_hash[:12]} (another software stack?): restore "
                f"{model.artifact_path}, then resume"
            )
        model.artifact_path = str(path)
        job.state = JobState.DONE
        job.error = job.traceback = job.log_tail = None
        return job.state

    def _add_model(
        self, session: Session, job: Job, *, timesteps: int, digest: str, path: Path
    ) -> Model:
        spec = job.spec
        model = Model(
            run_id=self.run_id,
            job_id=job.id,
            origin=ModelOrigin(job.kind),
            parent_id=spec["parent_model_id"],
            algo=spec["algo"],
            env_id=spec["env_id"],
            weights=spec["weights"],
            seed=job.seed,
            timesteps=timesteps,
            artifact_hash=digest,
            artifact_path=str(path),
        )
        session.add(model)
        session.flush()
        return model

    def _settle(
        self,
        session: Session,
        job: Job,
        model: Model,
        written: Mapping[repo.EpisodeKey, repo.EpisodeTable] | None = None,
    ) -> None:
        """The job is done with `model` (the one it trained, or the one it evaluated), whose
        episodes are stored (`written`: those of a new model, as written); a report changes no
        model's description."""
        if self.features.space.scales is not None and job.kind != JobKind.REPORT:
            self.features.describe(session, model, written)
        job.state, job.model_id = JobState.DONE, model.id
        job.error = job.traceback = job.log_tail = None


def _utc(epoch: float) -> datetime:
    """A worker's epoch seconds as the naive UTC the database holds (`db.models.utcnow`)."""
    return datetime.fromtimestamp(epoch, UTC).replace(tzinfo=None)

"""The job lifecycle: make a stage's jobs, then run them (reuse, submit, store each outcome).

A job is `pending -> running -> done | failed` (`db.lifecycle`, where every legal move is
listed). `new_jobs` writes a stage's jobs with their specs (`workers.specs.JobSpec.to_json`) and
identity keys; `JobRunner` schedules: it takes each open job and either reuses the same training
done before (`reuse_trainings`) or submits it to the dispatcher, and hands every outcome as it
arrives to `orchestrator.outcomes.OutcomeWriter`, which stores it in one transaction, retrying a
failed attempt while attempts are left.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from contextlib import suppress
from pathlib import Path
from typing import Protocol

from sqlalchemy.orm import Session

from db.lifecycle import NewJob, add_jobs
from db.models import Model
from db.states import JobKind, JobState
from orchestrator.config import ExperimentConfig
from orchestrator.failpoints import failpoint
from orchestrator.outcomes import OutcomeWriter, TrackedJob
from orchestrator.progress import Observer
from orchestrator.seeding import derive_seed, eval_seeds, report_seeds
from workers.envs import adapter_for
from workers.outcome import TaskOutcome
from workers.specs import JobSpec, TrainSpec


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


_SEED_PATHS: dict[JobKind, Callable[[int, int], tuple[str | int, ...]]] = {
    JobKind.POOL: lambda _, slot: ("pool", slot),
    JobKind.CANDIDATE: lambda iteration, slot: ("candidate", iteration, slot),
    JobKind.FINAL: lambda _, slot: ("final", slot),
}
"""What a training job's seed is derived from (`orchestrator.seeding`)."""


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
    parent_hash = None if parent is None else parent.artifact_hash
    if kind == JobKind.POOL:
        algo, hyperparams = config.novice_learner()
    else:
        algo, hyperparams = config.algo, dict(config.hyperparams)
    jobs = []
    for slot, (w, steps) in enumerate(zip(weights, timesteps, strict=True)):
        path = _SEED_PATHS[kind](iteration, slot)
        seed = derive_seed(config.seed, *path)
        spec = JobSpec(
            train=TrainSpec(
                env_id=config.env_id,
                weights=w,
                seed=seed,
                timesteps=steps,
                algo=algo,
                hyperparams=hyperparams,
                checkpoint_every=config.checkpoint_every,  # where: per attempt, at dispatch
            ),
            eval_seeds=eval_seeds(config.seed, config.eval_episodes),
            eval_env_ids=tuple(config.extra_eval_envs),
            parent_model_id=None if parent is None else parent.id,
        )
        jobs.append(NewJob(slot, seed, spec.to_json(), spec.key(parent_hash)))
    add_jobs(session, run_id, kind=kind, iteration=iteration, jobs=jobs)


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
    report uses every worker). Iteration -1 is R's (`pool_report`), any other a learner's
    (`report`). Returns the next free slot."""
    seeds = report_seeds(config.seed, config.final_report_episodes)[episodes]
    slot = first_slot
    for model in models:
        for start in range(0, len(seeds), REPORT_CHUNK):
            new_evaluation_jobs(
                session,
                config,
                run_id=run_id,
                kind=JobKind.POOL_REPORT if iteration < 0 else JobKind.REPORT,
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
    on `seeds`, on its env and the extra evaluation envs, under `kind` (one that trains nothing:
    `report`, `pool_report`, `selection`, `demonstrator`)."""
    if not seeds:
        return
    jobs = []
    for slot, model in models.items():
        spec = JobSpec(
            train=None,
            env_id=config.env_id,
            eval_seeds=tuple(seeds),
            eval_env_ids=tuple(config.extra_eval_envs),
            parent_model_id=model.id,
        )
        jobs.append(NewJob(slot, seeds[0], spec.to_json(), spec.key(model.artifact_hash)))
    add_jobs(session, run_id, kind=kind, iteration=iteration, jobs=jobs)


# Running jobs ------------------------------------------------------------------------------------


@dataclasses.dataclass
class _Queued:
    """A job the runner holds, from queued to settled: its record and whether it is in flight."""

    job: TrackedJob
    background: bool
    in_flight: bool = False


class JobRunner:
    """Schedules the open jobs of one run's stages to a settled state (`done` or `failed`)."""

    def __init__(
        self,
        writer: OutcomeWriter,
        *,
        config: ExperimentConfig,
        storage: Path,
        tensorboard_dir: Path | None,
        dispatcher: Dispatcher,
        observer: Observer,
        poll_interval: float,
        heartbeat: Callable[[], None],
    ) -> None:
        """`writer` stores what happens to each job; `storage` is the run's folder (its
        checkpoints), `heartbeat` is called on every poll."""
        self.writer = writer
        self.config = config
        self.storage = storage
        self.tensorboard_dir = tensorboard_dir
        self.dispatcher = dispatcher
        self.observer = observer
        self.poll_interval = poll_interval
        self.heartbeat = heartbeat
        # What is queued or in flight, across stages (background reports outlive a stage).
        self._held: dict[int, _Queued] = {}
        self._queue_first: deque[int] = deque()
        self._queue_later: deque[int] = deque()
        self._last_shared: tuple[int, object] | None = None  # model id, dispatcher handle

    def run(self, job_ids: Sequence[int], *, background: Sequence[int] = ()) -> None:
        """Run `job_ids` until each is settled, keeping at most `workers` tasks in flight.

        `background` jobs (held-out reports) are queued behind them and use the workers they
        leave free; those still queued or in flight when `job_ids` are settled go on into the
        next call, so reports overlap the next stage's training instead of delaying it.
        The done trainings whose models they need but whose artifacts are damaged run first
        (`OutcomeWriter.load`), and before each of those the ones it needs in turn."""
        new = [j for j in (*job_ids, *background) if j not in self._held]
        tracked, remakes = self.writer.load(new) if new else ([], [])
        # A remake may start from a damaged artifact too: the deepest of the chain trains first.
        # One needed both directly and by a deeper remake moves down to the deeper level, so
        # that it is settled before the remake that starts from its model is submitted.
        chain: list[tuple[list[TrackedJob], list[int]]] = []
        while remakes:
            loaded, deeper = self.writer.load(remakes)
            chain.append((loaded, remakes))
            chain = [(jobs, [j for j in ids if j not in deeper]) for jobs, ids in chain]
            remakes = deeper
        for loaded, ids in reversed(chain):
            self._hold(loaded, ids, background=False)
            self._until_settled(set(ids))
        self._hold(tracked, job_ids, background=False)
        self._hold(tracked, background, background=True)
        self._until_settled(set(job_ids))

    def _hold(self, jobs: Sequence[TrackedJob], order: Sequence[int], *, background: bool) -> None:
        """Queue those of `jobs` not held yet, in the order of `order` (slot order)."""
        queue = self._queue_later if background else self._queue_first
        by_id = {job.job_id: job for job in jobs}
        for job_id in order:
            if job_id in by_id and job_id not in self._held:
                self._held[job_id] = _Queued(by_id[job_id], background)
                queue.append(job_id)

    def _until_settled(self, waiting: set[int]) -> None:
        dispatcher = self.dispatcher
        while waiting:
            self._fill(waiting)
            if outcomes := dispatcher.wait(self.poll_interval):
                self._store(outcomes, waiting)
            for key, (done, total, _) in dispatcher.progress().items():
                if (running := self._held.get(key)) is not None and running.in_flight:
                    self.observer.job_progress(key, running.job.label, done, total)
            self.heartbeat()

    def _store(self, outcomes: Sequence[TaskOutcome], waiting: set[int]) -> None:
        """Store the outcomes of one wait in one transaction (`OutcomeWriter.store`), then
        settle or requeue each job; an outcome that could not be stored is raised once the
        others are settled."""
        for outcome in outcomes:
            self._held[outcome.key].in_flight = False
        stored = self.writer.store([(self._held[o.key].job, o) for o in outcomes])
        for outcome in outcomes:
            if (state := stored.states.get(outcome.key)) is None:
                continue
            held = self._held[outcome.key]
            if state == JobState.DONE:
                self._settled(held, waiting, ok=True)
                continue
            retry = state == JobState.PENDING
            message = f"{outcome.error} ({'retrying' if retry else 'giving up'})"
            if not retry:
                self._settled(held, waiting, ok=False, message=message)
                continue
            self.observer.job_finished(outcome.key, held.job.label, ok=False, message=message)
            (self._queue_later if held.background else self._queue_first).append(outcome.key)
        if stored.error is not None:
            raise stored.error

    def _fill(self, waiting: set[int]) -> None:
        """Reuse or submit queued jobs until every worker is busy or nothing is queued, looking
        up the earlier trainings of as many jobs as there are free workers in one query, and
        marking those submitted running in one transaction."""
        dispatcher = self.dispatcher
        while (free := dispatcher.workers - dispatcher.in_flight) > 0 and (
            batch := self._take(free)
        ):
            keys = {k for j in batch if (k := j.training_key) is not None and not j.remake}
            found = self.writer.reusable(keys) if self.config.reuse_trainings and keys else {}
            submitted: list[tuple[TrackedJob, str]] = []
            try:
                for job in batch:
                    if (task_id := self._start(job, found)) is not None:
                        self._held[job.job_id].in_flight = True
                        submitted.append((job, task_id))
                        continue
                    # The first done job of its key for the jobs after it if older than the one
                    # it reused, as a lookup of their own would find.
                    key = job.training_key
                    if key is not None:
                        found[key] = min(found[key], job.job_id)
                    self._settled(self._held[job.job_id], waiting, ok=True, reused=True)
            except BaseException:
                # What was submitted is running (a Ctrl-C's jobs go back to pending, noted), if
                # the database takes it; the error that stopped the batch is the one raised.
                with suppress(Exception):
                    if submitted:
                        self.writer.started(submitted)
                raise
            if submitted:
                self.writer.started(submitted)
                for kind in dict.fromkeys(job.kind for job, _ in submitted):
                    failpoint(f"{kind}_job_started")  # none of them can have finished

    def _take(self, count: int) -> list[TrackedJob]:
        """Up to `count` queued jobs, first those of the stage, then the background ones."""
        taken: list[TrackedJob] = []
        for queue in (self._queue_first, self._queue_later):
            while queue and len(taken) < count:
                taken.append(self._held[queue.popleft()].job)
        return taken

    def _settled(
        self, held: _Queued, waiting: set[int], *, ok: bool, message: str = "", reused: bool = False
    ) -> None:
        job = held.job
        del self._held[job.job_id]
        waiting.discard(job.job_id)
        label = f"{job.label} (reused)" if reused else job.label
        self.observer.job_finished(job.job_id, label, ok=ok, message=message)
        if ok:
            failpoint(f"{job.kind}_job_stored")

    def _start(self, job: TrackedJob, found: Mapping[str, int]) -> str | None:
        """Store what the same job done before (`found`, by training key) produced as this
        job's, or else submit it. Returns the task id of a submission, None for a reuse."""
        done_id = None if job.training_key is None or job.remake else found.get(job.training_key)
        if done_id is not None and self.writer.reuse(job, done_id):
            return None
        parent_id = job.spec.parent_model_id
        parent_ref = None if parent_id is None else self._shared(parent_id)
        return self.dispatcher.submit(job.job_id, self._attempt_spec(job), parent_ref)

    def _attempt_spec(self, job: TrackedJob) -> JobSpec:
        """The job's spec with this attempt's checkpoint and TensorBoard folders where it has
        them, absolute (a Ray worker's working directory is its node's, `ray start`'s, not
        ours); else the stored spec itself, not rebuilt (a rebuild checks it all again)."""
        train = job.spec.train
        if train is None:
            return job.spec
        checkpoints = logs = None
        if train.checkpoint_every:
            checkpoints = str((self.storage / "checkpoints" / f"job-{job.job_id}").absolute())
        if self.tensorboard_dir is not None:
            logs = str((self.tensorboard_dir / f"job-{job.job_id}").absolute())
        if (checkpoints, logs) == (train.checkpoint_dir, train.tensorboard_dir):
            return job.spec
        attempt = dataclasses.replace(train, checkpoint_dir=checkpoints, tensorboard_dir=logs)
        return dataclasses.replace(job.spec, train=attempt)

    def _shared(self, model_id: int) -> object:
        """The dispatcher's handle to model `model_id`'s artifact, read and its hash checked
        only when it is not the last one shared: an iteration's candidates all start from one
        parent, and a model's report jobs are queued one after another (docs/BENCHMARKS.md,
        "Scale")."""
        if self._last_shared is None or self._last_shared[0] != model_id:
            data = self.writer.artifact(model_id)
            self._last_shared = model_id, self.dispatcher.share(model_id, data)
        return self._last_shared[1]

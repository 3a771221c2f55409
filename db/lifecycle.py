"""The storage contract of the job and run lifecycles: the only code that changes a job's, a
run's or an iteration's state.

The legal transitions are data (`JOB_TRANSITIONS`, `RUN_TRANSITIONS`, `ITERATION_TRANSITIONS`);
every function here checks its move against them and raises `IllegalTransitionError` (nothing
is changed) for any other. Like the rest of `db`, each function adds to the caller's session
(`db.engine.session_scope`), so that a transition and whatever is written with it commit or roll
back together. The coordinator's side (`orchestrator.jobs`, `orchestrator.coordinator`,
`orchestrator.recording`) decides which move to make; this module decides whether it may.

    job:  (new) -> pending -> running -> done | failed
          running -> pending        an attempt failed with attempts left; resume; Ctrl-C
          pending -> done           reused: the same training done before (`reusable_jobs`)
          failed -> pending         resume of a failed run retries it (attempts from 0)
          done -> running           trained again to remake its damaged artifact (model kept)
    run:  created -> pool_init -> running -> done
          any active state -> failed | interrupted;  failed | interrupted -> pool_init | running
    iteration: training -> updated
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from db.models import Iteration, Job, Model, Run, utcnow
from db.repository import StoredStateError, jobs_in_state
from db.states import IterationState, JobKind, JobState, RunState

_J, _R = JobState, RunState

JOB_TRANSITIONS: Mapping[JobState, frozenset[JobState]] = {
    _J.PENDING: frozenset({_J.RUNNING, _J.DONE}),
    _J.RUNNING: frozenset({_J.DONE, _J.PENDING, _J.FAILED}),
    _J.FAILED: frozenset({_J.PENDING}),
    _J.DONE: frozenset({_J.RUNNING}),
}
"""Job state -> the states it may move to (module docstring)."""

RUN_TRANSITIONS: Mapping[RunState, frozenset[RunState]] = {
    _R.CREATED: frozenset({_R.POOL_INIT, _R.FAILED, _R.INTERRUPTED}),
    _R.POOL_INIT: frozenset({_R.RUNNING, _R.FAILED, _R.INTERRUPTED}),
    _R.RUNNING: frozenset({_R.DONE, _R.FAILED, _R.INTERRUPTED}),
    _R.FAILED: frozenset({_R.POOL_INIT, _R.RUNNING}),
    _R.INTERRUPTED: frozenset({_R.POOL_INIT, _R.RUNNING}),
    _R.DONE: frozenset(),
}
"""Run state -> the states it may move to; `done` is final."""

ITERATION_TRANSITIONS: Mapping[IterationState, frozenset[IterationState]] = {
    IterationState.TRAINING: frozenset({IterationState.UPDATED}),
    IterationState.UPDATED: frozenset(),
}


class IllegalTransitionError(StoredStateError):
    """A move the lifecycle does not allow (`JOB_TRANSITIONS`, `RUN_TRANSITIONS`): a bug in the
    caller, or a row changed behind the coordinator's back. Nothing was changed."""

    def __init__(self, what: str, row_id: int, current: StrEnum, target: StrEnum) -> None:
        self.what, self.row_id, self.current, self.target = what, row_id, current, target
        super().__init__(f"{what} {row_id}: {current} -> {target} is not a legal transition")


def _check(
    table: Mapping[Any, frozenset[Any]], what: str, row_id: int, current: Any, target: Any
) -> None:
    if target not in table[current]:
        raise IllegalTransitionError(what, row_id, current, target)


# Jobs --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class NewJob:
    """One job of a stage as `add_jobs` writes it (`pending`, no attempt yet)."""

    slot: int
    seed: int
    spec: dict[str, Any]
    """the stored spec (`workers.specs.JobSpec.to_json()`)"""
    training_key: str
    """its identity (`JobSpec.key`): what `reusable_jobs` finds it by"""

    @property
    def trains(self) -> bool:
        """Its stored spec trains a model (`JobSpec.to_json` marks one that only evaluates)."""
        return not self.spec.get("evaluate_only", False)


class JobKindError(StoredStateError):
    """A job whose spec trains under a kind that only evaluates, or the reverse: a bug in the
    caller. Nothing was written."""


def add_jobs(
    session: Session, run_id: int, *, kind: JobKind, iteration: int, jobs: Sequence[NewJob]
) -> list[Job]:
    """Add one stage's jobs, each `pending`; returns them (ids assigned). Raises `JobKindError`
    for a job whose spec does not do what `kind` says."""
    for job in jobs:
        if job.trains != kind.trains:
            does = "trains" if job.trains else "only evaluates"
            raise JobKindError(f"a {kind} job's spec {does} (slot {job.slot})")
    rows = [
        Job(
            run_id=run_id,
            kind=kind,
            iteration=iteration,
            slot=job.slot,
            seed=job.seed,
            spec=job.spec,
            training_key=job.training_key,
            state=JobState.PENDING,
            attempts=0,
        )
        for job in jobs
    ]
    session.add_all(rows)
    session.flush()
    return rows


def start_job(job: Job, *, task_id: str) -> None:
    """An attempt of `job` is submitted as task `task_id`: `pending -> running`, or, for a done
    job trained again to remake its artifact, `done -> running` (its model is kept)."""
    _check(JOB_TRANSITIONS, "job", job.id, job.state, JobState.RUNNING)
    if job.state == JobState.DONE and job.model_id is None:
        raise StoredStateError(f"job {job.id} is done without a model")
    job.state = JobState.RUNNING
    job.attempts += 1
    job.started_at, job.ray_task_id = utcnow(), task_id


def settle_job(job: Job, *, model_id: int, reused_job_id: int | None = None) -> None:
    """`job` is done with `model_id` (the model it trained, or the one it evaluated): `running ->
    done`, or `pending -> done` when it took job `reused_job_id`'s result instead of running."""
    if reused_job_id is None and job.state == JobState.PENDING:
        raise IllegalTransitionError("job", job.id, job.state, JobState.DONE)
    _check(JOB_TRANSITIONS, "job", job.id, job.state, JobState.DONE)
    if job.model_id is not None and job.model_id != model_id:
        raise StoredStateError(f"job {job.id} made model {job.model_id}, not {model_id}")
    job.state, job.model_id = JobState.DONE, model_id
    job.error = job.traceback = job.log_tail = None
    if reused_job_id is not None:
        job.reused_job_id = reused_job_id
        job.started_at = job.finished_at = utcnow()
        job.train_seconds = job.eval_seconds = 0.0


def fail_attempt(
    job: Job,
    *,
    error: str | None,
    traceback: str | None,
    log_tail: str | None,
    max_attempts: int,
) -> JobState:
    """`job`'s running attempt failed: `running -> pending` while it has attempts left (it is
    submitted again), else `running -> failed`. Returns the new state."""
    target = JobState.FAILED if job.attempts >= max_attempts else JobState.PENDING
    _check(JOB_TRANSITIONS, "job", job.id, job.state, target)
    job.state = target
    job.error, job.traceback, job.log_tail = error, traceback, log_tail
    return target


def reopen_running_jobs(session: Session, run_id: int, *, error: str | None = None) -> list[Job]:
    """The run's running jobs go back to `pending` (their attempts count): a coordinator that
    stopped (a crash, `kill -9`, Ctrl-C) left them unsettled, and they are submitted again.
    `error`, when given, says why on each."""
    jobs = jobs_in_state(session, run_id, JobState.RUNNING)
    for job in jobs:
        _check(JOB_TRANSITIONS, "job", job.id, job.state, JobState.PENDING)
        job.state = JobState.PENDING
        if error is not None:
            job.error = error
    return jobs


def retry_failed_jobs(session: Session, run_id: int) -> list[Job]:
    """The run's failed jobs go back to `pending` with no attempt made: `resume` of a failed
    run tries them again."""
    jobs = jobs_in_state(session, run_id, JobState.FAILED)
    for job in jobs:
        _check(JOB_TRANSITIONS, "job", job.id, job.state, JobState.PENDING)
        job.state, job.attempts = JobState.PENDING, 0
    return jobs


def reusable_jobs(session: Session, training_keys: Collection[str]) -> dict[str, int]:
    """Per key of `training_keys`, the first done job (of any run, lowest id) with it whose
    model is stored (the one it trained, or for an evaluation the one it evaluated); keys never
    done here are left out. One query for a batch of submissions."""
    query = (
        select(Job.training_key, func.min(Job.id))
        .join(Model, Job.model_id == Model.id)
        .where(Job.training_key.in_(list(training_keys)), Job.state == JobState.DONE)
        .group_by(Job.training_key)
    )
    return {key: job_id for key, job_id in session.execute(query) if key is not None}


# Runs and iterations -----------------------------------------------------------------------------


def set_run_state(run: Run, state: RunState, *, message: str | None = None) -> None:
    """Move `run` to `state` (`RUN_TRANSITIONS`), with `message` as `runs.message` (None clears
    it)."""
    _check(RUN_TRANSITIONS, "run", run.id, run.state, state)
    run.state, run.message = state, message


def mark_updated(it: Iteration) -> None:
    """Iteration t's update is written: `training -> updated`."""
    _check(ITERATION_TRANSITIONS, "iteration", it.index, it.state, IterationState.UPDATED)
    it.state = IterationState.UPDATED

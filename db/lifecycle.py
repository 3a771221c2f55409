"""The storage contract of the job and run lifecycles: the only code that changes a job's, a
run's or an iteration's state.

The legal transitions are data (`JOB_TRANSITIONS`, `RUN_TRANSITIONS`, `ITERATION_TRANSITIONS`);
every function here checks its move against them and raises `IllegalTransitionError` (nothing
is changed) for any other. The batch functions (`start_jobs`, `settle_jobs`) check it in the
statement: one conditional UPDATE whose WHERE holds the legal source states, in a savepoint, so
that a batch moves whole or not at all, and a row another writer moved meanwhile is refused.
Like the rest of `db`, each function adds to the caller's session (`db.engine.session_scope`), so
that a transition and whatever is written with it commit or roll back together. The coordinator's
side (`orchestrator.jobs`, `orchestrator.coordinator`, `orchestrator.recording`) decides which move
to make; this module decides whether it may.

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

from sqlalchemy import Update, bindparam, func, or_, select, update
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


def start_jobs(session: Session, task_ids: Mapping[int, str]) -> None:
    """The jobs of `task_ids` (job id -> the task id of its submitted attempt) are running:
    `pending -> running`, or, for a done job trained again to remake its artifact, `done ->
    running` (its model is kept); attempts + 1, `started_at`, `ray_task_id`. One conditional
    UPDATE for them all (`_moved`): a job in another state is refused, and none is changed."""
    if not task_ids:
        return
    now = utcnow()
    params = [{"job_id": j, "task_id": task, "now": now} for j, task in task_ids.items()]
    _moved(session, _START, params, JobState.RUNNING)


RESULT_COLUMNS = frozenset({"train_seconds", "eval_seconds", "resumed_from"})
"""The columns of a job's attempt that only a result gives (a failed attempt leaves them as
they were)."""

ATTEMPT_COLUMNS = RESULT_COLUMNS | {
    "host",
    "node_id",
    "finished_at",
    "worker_started_at",
    "worker_finished_at",
}
"""The columns of a job's attempt that its task reported: where and when it ran, and
`RESULT_COLUMNS` (`settle_jobs`)."""

# The batch moves' statements, built once: building one costs more than running it
# (docs/DESIGN-NOTES.md, "Hot statements are built once"). The legal source states are in the
# WHERE (OR, not IN: an executemany takes no expanding IN).
_START = (
    update(Job)
    .where(
        Job.id == bindparam("job_id"),
        or_(*(Job.state == s for s, targets in JOB_TRANSITIONS.items() if _J.RUNNING in targets)),
        or_(Job.state != JobState.DONE, Job.model_id.is_not(None)),
    )
    .values(
        state=JobState.RUNNING,
        attempts=Job.attempts + 1,
        started_at=bindparam("now"),
        ray_task_id=bindparam("task_id"),
    )
)
_SETTLE = (
    update(Job)
    .where(
        Job.id == bindparam("job_id"),
        Job.state == JobState.RUNNING,
        or_(Job.model_id.is_(None), Job.model_id == bindparam("model_id")),
    )
    .values(
        state=JobState.DONE,
        model_id=bindparam("model_id"),
        error=None,
        traceback=None,
        log_tail=None,
        **{name: bindparam(f"a_{name}") for name in sorted(ATTEMPT_COLUMNS)},
    )
)


def settle_jobs(
    session: Session, made: Mapping[int, int], *, attempts: Mapping[int, Mapping[str, Any]]
) -> None:
    """The running jobs of `made` (job id -> the model it trained) are done with their models,
    as `settle_job` without a reuse, each with its attempt's columns (`attempts[job_id]`, the
    keys of `ATTEMPT_COLUMNS`). One conditional UPDATE for them all (`_moved`): a job not
    running, or one that made another model before, is refused, and none is changed."""
    if not made:
        return
    for job_id in made:
        if set(attempts.get(job_id, ())) != ATTEMPT_COLUMNS:
            raise ValueError(f"job {job_id}: an attempt's columns are {sorted(ATTEMPT_COLUMNS)}")
    params = [
        {"job_id": job_id, "model_id": model_id}
        | {f"a_{name}": value for name, value in attempts[job_id].items()}
        for job_id, model_id in made.items()
    ]
    _moved(session, _SETTLE, params, JobState.DONE, made)


def settle_job(job: Job, *, model_id: int, reused_job_id: int | None = None) -> None:
    """`job` is done with `model_id` (the model it trained, or the one it evaluated): `running ->
    done`, or `pending -> done` when it took job `reused_job_id`'s result instead of running."""
    refused = _settle_refusal(job.id, job.state, job.model_id, model_id, reused=reused_job_id)
    if refused is not None:
        raise refused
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
    found = session.execute(_REUSABLE, {"keys": list(training_keys)})
    return {key: job_id for key, job_id in found if key is not None}


_REUSABLE = (
    select(Job.training_key, func.min(Job.id))
    .join(Model, Job.model_id == Model.id)
    .where(Job.training_key.in_(bindparam("keys", expanding=True)), Job.state == JobState.DONE)
    .group_by(Job.training_key)
)


def _moved(
    session: Session,
    statement: Update,
    params: list[dict[str, Any]],
    target: JobState,
    made: Mapping[int, int] | None = None,
) -> None:
    """Run a conditional UPDATE of jobs (one row per parameter set) in a savepoint; when it
    changes fewer rows than it names, roll it back and raise for the first job it refused.
    Rows of those jobs the session holds are expired: the statement wrote past them."""
    session.flush()  # what the session holds goes first
    job_ids = [p["job_id"] for p in params]
    nested = session.begin_nested()
    connection = session.connection()  # after begin_nested: the session emits the SAVEPOINT here
    if session.get_bind().dialect.supports_sane_multi_rowcount:
        changed = connection.execute(statement, params).rowcount
    else:  # a driver that cannot count an executemany's rows (psycopg2) counts each statement's
        changed = sum(connection.execute(statement, p).rowcount for p in params)
    if changed == len(params):
        nested.commit()
        for job_id in job_ids:  # by identity key: nothing is loaded
            if (row := session.identity_map.get(Session.identity_key(Job, job_id))) is not None:
                session.expire(row)
        return
    nested.rollback()
    raise _refusal(session, job_ids, target, made or {}) or StoredStateError(
        f"jobs {sorted(job_ids)}: a conditional update changed {changed} of them"
    )


def _refusal(
    session: Session, job_ids: Sequence[int], target: JobState, made: Mapping[int, int]
) -> StoredStateError | None:
    """Why a move of `job_ids` to `target` is refused: the error for the first job (lowest id)
    whose stored row refuses it (`made`: the models of a move to done), None when none does."""
    query = select(Job.id, Job.state, Job.model_id).where(Job.id.in_(job_ids))
    stored = {job_id: (state, model_id) for job_id, state, model_id in session.execute(query)}
    for job_id in sorted(job_ids):
        if job_id not in stored:
            return StoredStateError(f"job {job_id} does not exist in this database")
        state, model_id = stored[job_id]
        if target == JobState.DONE:
            refused = _settle_refusal(job_id, state, model_id, made[job_id], reused=None)
        else:
            refused = _start_refusal(job_id, state, model_id)
        if refused is not None:
            return refused
    return None


def _start_refusal(job_id: int, state: JobState, model_id: int | None) -> StoredStateError | None:
    """Why job `job_id` may not go `-> running`, if it may not."""
    if JobState.RUNNING not in JOB_TRANSITIONS[state]:
        return IllegalTransitionError("job", job_id, state, JobState.RUNNING)
    if state == JobState.DONE and model_id is None:
        return StoredStateError(f"job {job_id} is done without a model")
    return None


def _settle_refusal(
    job_id: int, state: JobState, model_id: int | None, made: int, *, reused: int | None
) -> StoredStateError | None:
    """Why job `job_id` may not be done with model `made` (`reused`: the job whose result it
    takes instead of running), if it may not."""
    if JobState.DONE not in JOB_TRANSITIONS[state] or (
        reused is None and state == JobState.PENDING
    ):
        return IllegalTransitionError("job", job_id, state, JobState.DONE)
    if model_id is not None and model_id != made:
        return StoredStateError(f"job {job_id} made model {model_id}, not {made}")
    return None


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

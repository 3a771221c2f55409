"""The storage contract of the job and run lifecycles (`db.lifecycle`), on every backend: each
legal transition is written and read back, each other one raises `IllegalTransitionError` and
changes nothing (the `module_url` fixture is in conftest.py: SQLite always, PostgreSQL where
`MINSUB_TEST_POSTGRES_URL` names a server)."""

from __future__ import annotations

import itertools
import uuid
from collections.abc import Callable, Iterator
from datetime import datetime

import pytest
from sqlalchemy import Engine, event, update
from sqlalchemy.orm import Session, object_session

from db import lifecycle
from db.engine import make_engine, session_scope
from db.lifecycle import JOB_TRANSITIONS, RUN_TRANSITIONS, IllegalTransitionError, NewJob
from db.models import Job, Model, Run
from db.repository import StoredStateError
from db.schema import upgrade
from db.states import JobKind, JobState, ModelOrigin, RunState

MAX_ATTEMPTS = 3


@pytest.fixture(scope="module")
def engine(module_url: str) -> Iterator[Engine]:
    """One database per backend for the module: each test writes a run and jobs of its own."""
    engine = make_engine(module_url)
    upgrade(engine)
    yield engine
    engine.dispose()


def _run(session: Session, state: RunState = RunState.RUNNING) -> Run:
    run = Run(config={}, seed=0, env_id="x", features=["a"], versions={}, state=state)
    session.add(run)
    session.flush()
    return run


def _model(session: Session, run: Run, job: Job | None = None) -> Model:
    model = Model(
        run_id=run.id,
        job_id=None if job is None else job.id,
        origin=ModelOrigin.CANDIDATE,
        algo="ppo",
        env_id="x",
        weights={},
        seed=0,
        timesteps=1,
        artifact_hash="0" * 64,
        artifact_path="/nowhere",
    )
    session.add(model)
    session.flush()
    return model


def _jobs(session: Session, run: Run, keys: list[str], iteration: int = 0) -> list[Job]:
    jobs = [NewJob(slot, 100 + slot, {"k": key}, key) for slot, key in enumerate(keys)]
    return lifecycle.add_jobs(
        session, run.id, kind=JobKind.CANDIDATE, iteration=iteration, jobs=jobs
    )


def _put(engine: Engine, job_id: int, state: JobState, *, attempts: int = 1) -> None:
    """Put a job in `state` behind the contract's back, as a stored row would be (a done one
    with a model of its own)."""
    with session_scope(engine) as session:
        job = session.get(Job, job_id)
        assert job is not None
        run = session.get(Run, job.run_id)
        assert run is not None
        made = _model(session, run, job).id if state == JobState.DONE else None
        session.execute(
            update(Job)
            .where(Job.id == job_id)
            .values(state=state, attempts=attempts, model_id=made)
        )


def _stored(engine: Engine, job_id: int) -> Job:
    with session_scope(engine) as session:
        job = session.get(Job, job_id)
        assert job is not None
        return job


def _session_of(row: object) -> Session:
    session = object_session(row)
    assert session is not None
    return session


def _aim(target: JobState, model_id: int) -> Callable[[Job], object]:
    """The contract's move that takes a job to `target`."""
    if target == JobState.RUNNING:
        return lambda job: lifecycle.start_jobs(_session_of(job), {job.id: "task"})
    if target == JobState.DONE:
        return lambda job: lifecycle.settle_job(
            job, model_id=job.model_id or model_id, reused_job_id=None
        )
    if target == JobState.FAILED:
        return lambda job: lifecycle.fail_attempt(
            job, error="e", traceback="tb", log_tail=None, max_attempts=0
        )
    return lambda job: lifecycle.fail_attempt(
        job, error="e", traceback="tb", log_tail=None, max_attempts=99
    )


def _one_job(engine: Engine) -> tuple[int, int]:
    with session_scope(engine) as session:
        run = _run(session)
        (job,) = _jobs(session, run, ["key"])
        return job.id, _model(session, run).id


def test_add_jobs_writes_pending_jobs_with_their_keys(engine: Engine) -> None:
    with session_scope(engine) as session:
        run = _run(session)
        jobs = _jobs(session, run, ["a", "b"], iteration=2)
        ids = [j.id for j in jobs]
    stored = [_stored(engine, i) for i in ids]
    assert [(j.state, j.attempts, j.slot, j.iteration) for j in stored] == [
        (JobState.PENDING, 0, 0, 2),
        (JobState.PENDING, 0, 1, 2),
    ]
    assert [j.training_key for j in stored] == ["a", "b"]
    assert stored[1].spec == {"k": "b"} and stored[1].seed == 101


LEGAL_JOB_MOVES = sorted((a, b) for a, targets in JOB_TRANSITIONS.items() for b in targets)


@pytest.mark.parametrize(("current", "target"), LEGAL_JOB_MOVES)
def test_each_legal_job_transition_is_stored(
    engine: Engine, current: JobState, target: JobState
) -> None:
    job_id, model_id = _one_job(engine)
    _put(engine, job_id, current)
    with session_scope(engine) as session:
        job = session.get(Job, job_id)
        assert job is not None
        if (current, target) == (JobState.PENDING, JobState.DONE):  # only a reuse does it
            lifecycle.settle_job(job, model_id=model_id, reused_job_id=7)
        elif (current, target) == (JobState.FAILED, JobState.PENDING):
            assert lifecycle.retry_failed_jobs(session, job.run_id) == [job]
        else:
            _aim(target, model_id)(job)
    stored = _stored(engine, job_id)
    assert stored.state == target
    if target == JobState.RUNNING:
        assert stored.attempts == 2 and stored.ray_task_id == "task"
    if target == JobState.DONE:
        assert stored.model_id is not None and stored.error is None
    if (current, target) == (JobState.PENDING, JobState.DONE):
        assert stored.reused_job_id == 7 and stored.train_seconds == 0.0
    if (current, target) == (JobState.FAILED, JobState.PENDING):
        assert stored.attempts == 0


ILLEGAL_JOB_MOVES = [
    (a, b) for a, b in itertools.product(JobState, JobState) if b not in JOB_TRANSITIONS[a]
] + [(JobState.PENDING, JobState.DONE)]  # settled without a reuse: it never ran


@pytest.mark.parametrize(("current", "target"), ILLEGAL_JOB_MOVES)
def test_each_illegal_job_transition_raises_and_changes_nothing(
    engine: Engine, current: JobState, target: JobState
) -> None:
    job_id, model_id = _one_job(engine)
    _put(engine, job_id, current)
    before = _stored(engine, job_id)
    with pytest.raises(IllegalTransitionError) as raised, session_scope(engine) as session:
        job = session.get(Job, job_id)
        assert job is not None
        _aim(target, model_id)(job)
    assert (raised.value.current, raised.value.target) == (current, target)
    after = _stored(engine, job_id)
    assert (after.state, after.attempts, after.error) == (before.state, before.attempts, None)


def test_a_failed_attempt_is_retried_until_the_attempts_are_spent(engine: Engine) -> None:
    job_id, model_id = _one_job(engine)
    states = []
    for _ in range(MAX_ATTEMPTS):
        with session_scope(engine) as session:
            job = session.get(Job, job_id)
            assert job is not None
            lifecycle.start_jobs(session, {job.id: "t"})
            states.append(
                lifecycle.fail_attempt(
                    job, error="boom", traceback="tb", log_tail="tail", max_attempts=MAX_ATTEMPTS
                )
            )
    assert states == [JobState.PENDING, JobState.PENDING, JobState.FAILED]
    stored = _stored(engine, job_id)
    assert (stored.attempts, stored.error, stored.traceback, stored.log_tail) == (
        MAX_ATTEMPTS,
        "boom",
        "tb",
        "tail",
    )
    with session_scope(engine) as session:  # resume retries it; then it succeeds
        (job,) = lifecycle.retry_failed_jobs(session, stored.run_id)
        lifecycle.start_jobs(session, {job.id: "t"})
        lifecycle.settle_job(job, model_id=model_id)
    stored = _stored(engine, job_id)
    assert (stored.state, stored.attempts, stored.error, stored.traceback) == (
        JobState.DONE,
        1,
        None,
        None,
    )


def test_a_remake_keeps_the_model_it_made(engine: Engine) -> None:
    job_id, model_id = _one_job(engine)
    _put(engine, job_id, JobState.DONE)
    made = _stored(engine, job_id).model_id
    with session_scope(engine) as session:
        job = session.get(Job, job_id)
        assert job is not None
        lifecycle.start_jobs(session, {job.id: "again"})
        assert job.model_id == made
        with pytest.raises(StoredStateError, match="made model"):
            lifecycle.settle_job(job, model_id=model_id)  # another model: refused
        lifecycle.settle_job(job, model_id=made or 0)
    assert _stored(engine, job_id).state == JobState.DONE


def test_reopen_running_jobs_touches_only_the_runs_running_jobs(engine: Engine) -> None:
    with session_scope(engine) as session:
        run, other = _run(session), _run(session)
        ids = [j.id for j in _jobs(session, run, ["a", "b", "c"])]
        (elsewhere,) = [j.id for j in _jobs(session, other, ["d"])]
    for job_id in (ids[0], ids[1], elsewhere):
        _put(engine, job_id, JobState.RUNNING)
    with session_scope(engine) as session:
        reopened = lifecycle.reopen_running_jobs(session, run.id, error="stopped")
        assert sorted(j.id for j in reopened) == ids[:2]
    states = [(_stored(engine, i).state, _stored(engine, i).error) for i in (*ids, elsewhere)]
    assert states == [
        (JobState.PENDING, "stopped"),
        (JobState.PENDING, "stopped"),
        (JobState.PENDING, None),
        (JobState.RUNNING, None),
    ]


def test_reusable_jobs_are_the_first_done_ones_with_a_model(engine: Engine) -> None:
    with session_scope(engine) as session:
        run = _run(session)
        k, p, f, b = (f"{uuid.uuid4().hex}-{name}" for name in "kpfb")  # keys of this test
        first, second, _pending = _jobs(session, run, [k, k, p])
        failed, bare = _jobs(session, run, [f, b], iteration=1)
        for job in (first, second):
            lifecycle.start_jobs(session, {job.id: "t"})
            lifecycle.settle_job(job, model_id=_model(session, run, job).id)
        lifecycle.start_jobs(session, {failed.id: "t"})
        lifecycle.fail_attempt(failed, error="e", traceback=None, log_tail=None, max_attempts=1)
        ids = first.id, bare.id
    # A job marked done without a model (a damaged row) is not reusable.
    with session_scope(engine) as session:
        session.execute(update(Job).where(Job.id == ids[1]).values(state=JobState.DONE))
    with session_scope(engine) as session:
        assert lifecycle.reusable_jobs(session, [k, p, f, b, "never"]) == {k: ids[0]}


def _attempt(host: str) -> dict[str, object]:
    return dict.fromkeys(lifecycle.ATTEMPT_COLUMNS) | {"host": host, "train_seconds": 1.5}


def _batch_move(session: Session, target: JobState, jobs: list[Job], models: list[int]) -> None:
    """The batch function of the contract that moves `jobs` to `target`."""
    if target == JobState.RUNNING:
        lifecycle.start_jobs(session, {job.id: f"task-{job.id}" for job in jobs})
        return
    made = {job.id: job.model_id or model for job, model in zip(jobs, models, strict=True)}
    lifecycle.settle_jobs(session, made, attempts={job.id: _attempt(f"h{job.id}") for job in jobs})


def _state_of(session: Session, job_id: int) -> tuple[JobState, int, str | None, str | None]:
    job = session.get(Job, job_id)
    assert job is not None
    return job.state, job.attempts, job.ray_task_id, job.host


@pytest.mark.parametrize("target", [JobState.RUNNING, JobState.DONE])
@pytest.mark.parametrize("current", list(JobState))
def test_a_batch_moves_every_job_or_none(
    engine: Engine, current: JobState, target: JobState
) -> None:
    """`start_jobs` and `settle_jobs` on a batch of a job that may move and one in `current`:
    both move when the second may too, else the second's refusal is raised and neither
    changes (one statement for the batch, in a savepoint)."""
    legal = target in JOB_TRANSITIONS[current] and (current, target) != (
        JobState.PENDING,
        JobState.DONE,
    )
    ready = JobState.RUNNING if target == JobState.DONE else JobState.PENDING
    with session_scope(engine) as session:
        run = _run(session)
        jobs = _jobs(session, run, ["one", "two"])
        models = [_model(session, run).id for _ in jobs]
    _put(engine, jobs[0].id, ready)
    _put(engine, jobs[1].id, current)
    with session_scope(engine) as session:
        before = [_state_of(session, job.id) for job in jobs]
    with session_scope(engine) as session:
        rows = [session.get(Job, job.id) for job in jobs]
        assert None not in rows
        if legal:
            _batch_move(session, target, rows, models)  # type: ignore[arg-type]
        else:
            with pytest.raises(IllegalTransitionError) as raised:
                _batch_move(session, target, rows, models)  # type: ignore[arg-type]
            assert (raised.value.row_id, raised.value.current) == (jobs[1].id, current)
            assert raised.value.target == target
        # The rows the session held read what the statement wrote.
        expected = [target, target] if legal else [ready, current]
        assert [row.state for row in rows] == expected  # type: ignore[union-attr]
    with session_scope(engine) as session:
        after = [_state_of(session, job.id) for job in jobs]
    if not legal:
        assert after == before
        return
    assert [state for state, *_ in after] == [target, target]
    if target == JobState.RUNNING:
        assert [(a, t) for _, a, t, _ in after] == [
            (b[1] + 1, f"task-{job.id}") for b, job in zip(before, jobs, strict=True)
        ]
    else:
        assert [h for *_, h in after] == [f"h{job.id}" for job in jobs]


@pytest.mark.parametrize("counted", [True, False], ids=["counted", "psycopg2-like"])
def test_a_batch_is_one_update_in_a_savepoint_and_names_its_first_refusal(
    engine: Engine, monkeypatch: pytest.MonkeyPatch, counted: bool
) -> None:
    """A legal batch of three is one UPDATE between a SAVEPOINT and its RELEASE, and reads no
    row (a driver that cannot count an executemany's rows: one UPDATE per job); a batch with
    two refused jobs raises for the lower id, and changes none of the three."""
    monkeypatch.setattr(engine.dialect, "supports_sane_multi_rowcount", counted)
    with session_scope(engine) as session:
        run = _run(session)
        jobs = [j.id for j in _jobs(session, run, ["x", "y", "z"])]
    statements: list[str] = []

    def note(_c: object, _cur: object, sql: str, *_: object) -> None:
        statements.append(sql.split()[0])

    event.listen(engine, "before_cursor_execute", note)
    try:
        with session_scope(engine) as session:
            lifecycle.start_jobs(session, {job_id: "t" for job_id in jobs})
    finally:
        event.remove(engine, "before_cursor_execute", note)
    updates = ["UPDATE"] * (1 if counted else 3)
    assert [s for s in statements if s not in ("BEGIN", "COMMIT")] == [
        "SAVEPOINT",
        *updates,
        "RELEASE",
    ]
    _put(engine, jobs[1], JobState.FAILED)
    _put(engine, jobs[2], JobState.FAILED)
    with session_scope(engine) as session:
        before = [_state_of(session, job_id) for job_id in jobs]
    with pytest.raises(IllegalTransitionError) as raised, session_scope(engine) as session:
        lifecycle.settle_jobs(
            session,
            dict.fromkeys(jobs, 1),
            attempts={job_id: _attempt("h") for job_id in jobs},
        )
    assert (raised.value.row_id, raised.value.current) == (jobs[1], JobState.FAILED)
    with session_scope(engine) as session:
        assert [_state_of(session, job_id) for job_id in jobs] == before


def test_settle_jobs_writes_the_model_the_attempt_and_clears_the_errors(engine: Engine) -> None:
    job_id, model_id = _one_job(engine)
    _put(engine, job_id, JobState.RUNNING)
    with session_scope(engine) as session:
        session.execute(
            update(Job).where(Job.id == job_id).values(error="e", traceback="tb", log_tail="t")
        )
    attempt = _attempt("node-1") | {"finished_at": datetime(2026, 1, 2, 3, 4, 5)}
    with session_scope(engine) as session:
        lifecycle.settle_jobs(session, {job_id: model_id}, attempts={job_id: attempt})
    stored = _stored(engine, job_id)
    assert (stored.state, stored.model_id, stored.host, stored.train_seconds) == (
        JobState.DONE,
        model_id,
        "node-1",
        1.5,
    )
    assert (stored.error, stored.traceback, stored.log_tail) == (None, None, None)
    assert stored.finished_at == datetime(2026, 1, 2, 3, 4, 5)


def test_settle_jobs_refuses_a_job_that_made_another_model(engine: Engine) -> None:
    with session_scope(engine) as session:
        run = _run(session)
        (job,) = _jobs(session, run, ["remade"])
        other = _model(session, run).id
    _put(engine, job.id, JobState.DONE)
    with session_scope(engine) as session:
        lifecycle.start_jobs(session, {job.id: "again"})  # a remake keeps its model
    with pytest.raises(StoredStateError, match="made model"), session_scope(engine) as session:
        lifecycle.settle_jobs(session, {job.id: other}, attempts={job.id: _attempt("h")})
    with session_scope(engine) as session:
        made = session.get(Job, job.id)
        assert made is not None and made.state == JobState.RUNNING
        lifecycle.settle_jobs(
            session, {job.id: made.model_id or 0}, attempts={job.id: _attempt("h")}
        )
    stored = _stored(engine, job.id)
    assert (stored.state, stored.host, stored.train_seconds) == (JobState.DONE, "h", 1.5)


def test_start_jobs_refuses_a_done_job_without_a_model_and_a_missing_one(engine: Engine) -> None:
    with session_scope(engine) as session:
        run = _run(session)
        (job,) = _jobs(session, run, ["bare"])
    with session_scope(engine) as session:
        session.execute(update(Job).where(Job.id == job.id).values(state=JobState.DONE))
    with pytest.raises(StoredStateError, match="without a model"), session_scope(engine) as s:
        lifecycle.start_jobs(s, {job.id: "t"})
    with pytest.raises(StoredStateError, match="does not exist"), session_scope(engine) as s:
        lifecycle.start_jobs(s, {job.id + 10**6: "t"})


def test_settle_jobs_takes_exactly_the_attempt_columns(engine: Engine) -> None:
    job_id, model_id = _one_job(engine)
    _put(engine, job_id, JobState.RUNNING)
    with pytest.raises(ValueError, match="columns"), session_scope(engine) as session:
        lifecycle.settle_jobs(session, {job_id: model_id}, attempts={job_id: {"host": "h"}})
    assert _stored(engine, job_id).state == JobState.RUNNING


LEGAL_RUN_MOVES = [
    (a, b) for a, b in itertools.product(RunState, RunState) if b in RUN_TRANSITIONS[a]
]
ILLEGAL_RUN_MOVES = [
    (a, b) for a, b in itertools.product(RunState, RunState) if b not in RUN_TRANSITIONS[a]
]


@pytest.mark.parametrize(("current", "target"), LEGAL_RUN_MOVES)
def test_each_legal_run_transition_is_stored(
    engine: Engine, current: RunState, target: RunState
) -> None:
    with session_scope(engine) as session:
        run_id = _run(session, current).id
    with session_scope(engine) as session:
        run = session.get(Run, run_id)
        assert run is not None
        lifecycle.set_run_state(run, target, message="why")
    with session_scope(engine) as session:
        run = session.get(Run, run_id)
        assert run is not None and (run.state, run.message) == (target, "why")


@pytest.mark.parametrize(("current", "target"), ILLEGAL_RUN_MOVES)
def test_each_illegal_run_transition_raises_and_changes_nothing(
    engine: Engine, current: RunState, target: RunState
) -> None:
    with session_scope(engine) as session:
        run_id = _run(session, current).id
    with (
        pytest.raises(IllegalTransitionError, match="not a legal transition"),
        session_scope(engine) as session,
    ):
        run = session.get(Run, run_id)
        assert run is not None
        lifecycle.set_run_state(run, target, message="why")
    with session_scope(engine) as session:
        run = session.get(Run, run_id)
        assert run is not None and (run.state, run.message) == (current, None)


def test_done_is_final_and_every_other_run_state_can_fail_or_be_resumed() -> None:
    assert RUN_TRANSITIONS[RunState.DONE] == frozenset()
    for state in RunState:
        if state.is_active():
            assert {RunState.FAILED, RunState.INTERRUPTED} <= RUN_TRANSITIONS[state]
        elif state != RunState.DONE:
            assert RUN_TRANSITIONS[state] == {RunState.POOL_INIT, RunState.RUNNING}

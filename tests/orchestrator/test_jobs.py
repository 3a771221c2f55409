"""`JobRunner`'s shortcuts on the way from an outcome to the database: a new model's episode arrays
made from its rows, its description from them, and a parent's artifact read once for the jobs
that start from it (or evaluate it) one after another."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import event, exc, select, update

from db.engine import make_engine, session_scope
from db.models import EpisodeArrays, Iteration, Job, Model, Run
from db.repository import StoredStateError, episodes_of, store_episode_arrays
from db.schema import upgrade
from db.states import JobKind, JobState, ModelOrigin, RunState
from orchestrator import failpoints
from orchestrator import features as features_module
from orchestrator import jobs as jobs_module
from orchestrator import outcomes as outcomes_module
from orchestrator.artifacts import read_artifact
from orchestrator.config import ExperimentConfig
from orchestrator.coordinator import Coordinator, create_run
from orchestrator.features import FeatureStore
from tests.orchestrator.scripted import ScriptedDispatcher, Submission
from tests.orchestrator.test_tracking import costs, report_costs
from tests.support import tiny_config
from workers.outcome import TaskOutcome

COLUMNS = [c for c in EpisodeArrays.__table__.columns if c.name != "id"]


def _drive(tmp_path: Path, config: ExperimentConfig) -> tuple[str, ScriptedDispatcher, Coordinator]:
    url = f"sqlite:///{tmp_path / 'runs.db'}"
    engine = make_engine(url)
    upgrade(engine)
    run_id = create_run(engine, config)
    dispatcher = ScriptedDispatcher(engine, costs, report=report_costs, workers=3)
    coordinator = Coordinator(
        engine, run_id, storage_root=tmp_path / "storage", dispatcher=dispatcher, poll_interval=0
    )
    assert coordinator.drive() == RunState.DONE
    return url, dispatcher, coordinator


def _arrays(url: str) -> dict[tuple[Any, ...], list[Any]]:
    with session_scope(make_engine(url)) as session:
        rows = session.execute(select(*COLUMNS)).all()
    return {tuple(r[:3]): list(r) for r in rows}


def test_episode_arrays_and_descriptions_are_those_the_episode_rows_give(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    reads: list[int] = []  # the models whose artifacts were read to be shared, in turn
    artifact = outcomes_module.OutcomeWriter.artifact

    def counted(self: outcomes_module.OutcomeWriter, model_id: int) -> bytes:
        reads.append(model_id)
        return artifact(self, model_id)

    monkeypatch.setattr(outcomes_module.OutcomeWriter, "artifact", counted)
    selection_reads: list[int] = []  # the models whose selection episodes the features read
    episodes_read = features_module.repo.episodes_of

    def read(session: Any, model_ids: Any, env_id: str, **kwargs: Any) -> Any:
        if "purpose" not in kwargs:
            selection_reads.extend(model_ids)
        return episodes_read(session, model_ids, env_id, **kwargs)

    monkeypatch.setattr(features_module.repo, "episodes_of", read)
    # Reports in chunks (`REPORT_CHUNK`) added to models that have episodes already, and
    # warm-started candidates, more of them than workers.
    config = tiny_config(iterations=2, candidates=5, report_episodes=25, final_report_episodes=45)
    assert config.warm_start
    url, dispatcher, coordinator = _drive(tmp_path, config)
    made = _arrays(url)
    engine = make_engine(url)
    with session_scope(engine) as session:
        store_episode_arrays(session.connection(), list(made))  # rebuilt from the rows
    assert _arrays(url) == made
    with session_scope(engine) as session:
        reports = session.scalars(select(Job).where(Job.kind == JobKind.REPORT)).all()
        assert max(len(j.spec["eval_seeds"]) for j in reports) == jobs_module.REPORT_CHUNK
        assert len({j.model_id for j in reports}) < len(reports)
        # Each description is the one made from its episodes read back.
        run = session.scalars(select(Run)).one()
        space = FeatureStore.of_run(run, config).space
        models = session.scalars(select(Model).where(Model.features.is_not(None))).all()
        assert len(models) > config.iterations * config.candidates
        for model in models:
            table = episodes_of(session, [model.id], config.env_id)
            assert model.features == space.as_dict(space.normalised(table).mean(axis=0))
            assert model.return_mean == float(table.returns.mean())
        # The features a new model's store left for the updates, which read no candidate's
        # episodes back, are those read back, bit for bit.
        remembered = coordinator.features._cache
        candidates = [m.id for m in models if m.origin == "candidate"]
        assert set(candidates) <= set(remembered)
        assert not set(candidates) & set(selection_reads)
        read_back = FeatureStore.of_run(run, config).normalised(session, candidates)
        for model_id in candidates:
            assert remembered[model_id].tobytes() == read_back[model_id].tobytes()
        made_by = {m.job_id: m.id for m in session.scalars(select(Model))}
    # A parent is read for the first of the jobs submitted one after another from it, only.
    parents = [made_by[s.parent_key] for s in dispatcher.submissions if s.parent_key is not None]
    assert reads == [p for i, p in enumerate(parents) if i == 0 or parents[i - 1] != p]
    assert len(reads) < len(parents) / 2


@pytest.mark.parametrize("also_deep", [False, True], ids=["chain", "chain-and-its-root"])
def test_a_chain_of_damaged_artifacts_is_remade_deepest_first(
    tmp_path: Path, also_deep: bool
) -> None:
    """Iteration 2's candidates start from iteration 1's chosen model, which started from
    iteration 0's; with both artifacts gone, the runner trains iteration 0's maker again, then
    iteration 1's, then the job that needs them: each remakes the same artifact. So too when
    another job needs iteration 0's model directly (a resumed run's held-out report of it): its
    maker is not submitted beside the remake that starts from its model."""
    config = tiny_config(iterations=3, candidates=2)
    assert config.warm_start
    url, _, _ = _drive(tmp_path, config)
    engine = make_engine(url)
    with session_scope(engine) as session:
        its = {i.index: i for i in session.scalars(select(Iteration).where(Iteration.run_id == 1))}
        models = {m.id: m for m in session.scalars(select(Model))}
        deep, shallow = models[its[1].parent_model_id or 0], models[its[2].parent_model_id or 0]
        assert shallow.parent_id == deep.id and deep.job_id and shallow.job_id
        needing = session.scalars(
            select(Job).where(Job.kind == JobKind.CANDIDATE, Job.iteration == 2)
        ).first()
        assert needing is not None
        needing_deep = session.scalars(
            select(Job).where(
                Job.kind == JobKind.CANDIDATE, Job.iteration == 1, Job.id != shallow.job_id
            )
        ).first()
        assert needing_deep is not None and needing_deep.spec["parent_model_id"] == deep.id
        attempts = {j.id: j.attempts for j in session.scalars(select(Job))}
        made = {m.id: (m.artifact_path, m.artifact_hash) for m in (deep, shallow)}
        needed = [needing.id, needing_deep.id] if also_deep else [needing.id]
        order = [deep.job_id, shallow.job_id, *needed]
    for path, _ in made.values():
        Path(path).unlink()
    dispatcher = ScriptedDispatcher(engine, costs, report=report_costs, workers=3)
    coordinator = Coordinator(
        engine, 1, storage_root=tmp_path / "storage", dispatcher=dispatcher, poll_interval=0
    )
    coordinator.jobs.run(needed)  # done: trained again too, as remakes
    assert [s.key for s in dispatcher.submissions] == order
    with session_scope(engine) as session:
        for job_id in order:
            job = session.get(Job, job_id)
            assert job is not None and job.state == JobState.DONE
            assert job.attempts == attempts[job_id] + 1
        for model_id, (_, digest) in made.items():
            model = session.get(Model, model_id)
            assert model is not None and model.artifact_hash == digest
            assert Path(model.artifact_path).is_file()


def test_a_moved_storage_folder_is_found_by_hash_and_nothing_trains_again(
    tmp_path: Path,
) -> None:
    """The run's storage moved to another path (another machine, a carried copy): the models
    its jobs need are found at their content-addressed paths there, checked against their hash,
    and their stored paths follow; nothing trains again. One damaged there is remade."""
    config = tiny_config(iterations=3, candidates=2)
    url, _, _ = _drive(tmp_path, config)
    engine = make_engine(url)
    with session_scope(engine) as session:
        its = {i.index: i for i in session.scalars(select(Iteration).where(Iteration.run_id == 1))}
        needing = session.scalars(
            select(Job).where(Job.kind == JobKind.CANDIDATE, Job.iteration == 2)
        ).first()
        assert needing is not None
        parent = session.get(Model, its[2].parent_model_id)
        assert parent is not None and parent.job_id is not None
        digest, maker = parent.artifact_hash, parent.job_id
    (tmp_path / "storage").rename(tmp_path / "moved")
    dispatcher = ScriptedDispatcher(engine, costs, report=report_costs, workers=3)
    coordinator = Coordinator(
        engine, 1, storage_root=tmp_path / "moved", dispatcher=dispatcher, poll_interval=0
    )
    coordinator.jobs.run([needing.id])  # done: it is trained again, as a remake of its model
    assert [s.key for s in dispatcher.submissions] == [needing.id]  # its parent: not remade
    moved = (tmp_path / "moved" / "run-1" / "models" / f"{digest}.zip").resolve()
    with session_scope(engine) as session:
        stored = session.get(Model, parent.id)
        assert stored is not None and stored.artifact_path == str(moved)
    # Damaged at the new place too: remade, as a missing artifact is.
    moved.write_bytes(moved.read_bytes()[:100])
    with session_scope(engine) as session:
        session.execute(update(Model).where(Model.id == parent.id).values(artifact_path="/gone"))
    dispatcher = ScriptedDispatcher(engine, costs, report=report_costs, workers=3)
    coordinator = Coordinator(
        engine, 1, storage_root=tmp_path / "moved", dispatcher=dispatcher, poll_interval=0
    )
    coordinator.jobs.run([needing.id])
    assert [s.key for s in dispatcher.submissions] == [maker, needing.id]
    read_artifact(moved, digest)


def test_a_model_lost_from_its_runs_folder_is_copied_from_another_runs_copy(
    tmp_path: Path,
) -> None:
    """A run's folder gone while a later run that reused its trainings keeps copies of the same
    bytes: the models its jobs need are copied back from those, checked against their hash, and
    nothing trains again."""
    config = tiny_config(iterations=3, candidates=2)
    url, _, _ = _drive(tmp_path, config)
    engine = make_engine(url)
    reusing = create_run(engine, config)
    dispatcher = ScriptedDispatcher(engine, costs, report=report_costs, workers=3)
    coordinator = Coordinator(
        engine, reusing, storage_root=tmp_path / "storage", dispatcher=dispatcher, poll_interval=0
    )
    assert coordinator.drive() == RunState.DONE and dispatcher.submissions == []  # all reused
    with session_scope(engine) as session:
        needing = session.scalars(
            select(Job).where(Job.run_id == 1, Job.kind == JobKind.CANDIDATE, Job.iteration == 2)
        ).first()
        assert needing is not None
        parent = session.get(Model, needing.spec["parent_model_id"])
        assert parent is not None
        digest, recorded = parent.artifact_hash, Path(parent.artifact_path)
    for artifact in (tmp_path / "storage" / "run-1" / "models").iterdir():
        artifact.unlink()
    dispatcher = ScriptedDispatcher(engine, costs, report=report_costs, workers=3)
    coordinator = Coordinator(
        engine, 1, storage_root=tmp_path / "storage", dispatcher=dispatcher, poll_interval=0
    )
    coordinator.jobs.run([needing.id])  # done: it is trained again, as a remake of its model
    assert [s.key for s in dispatcher.submissions] == [needing.id]  # its parent: copied
    read_artifact(recorded, digest)  # back in run 1's own folder
    with session_scope(engine) as session:
        stored = session.get(Model, parent.id)
        assert stored is not None and Path(stored.artifact_path) == recorded


class SecondCandidateWithoutAModel(ScriptedDispatcher):
    """Iteration 0's candidate in slot 1 comes back from its training without a model; every
    other job as scripted (all of a wait's submissions come back in that one wait)."""

    def _answer(self, entry: Submission) -> TaskOutcome:
        outcome = super()._answer(entry)
        if (entry.kind, entry.iteration, entry.slot) != ("candidate", 0, 1):
            return outcome
        assert outcome.result is not None
        broken = dataclasses.replace(outcome.result, model=None, model_hash=None)
        return dataclasses.replace(outcome, result=broken)


@pytest.mark.parametrize("fault", ["no model", "refused when settled"])
def test_one_wait_s_outcomes_commit_together_and_a_bad_one_rolls_back_only_itself(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, fault: str
) -> None:
    """`OutcomeWriter.store`: the candidates' three outcomes come back in one wait and are
    stored in one transaction; the one that cannot be stored rolls back its savepoint and is
    raised once the other two are committed and settled. "no model": a training without a
    model, found before anything is written; "refused when settled": its row names another
    model, so the storage contract refuses to settle it once the three are written together,
    which rolls back their savepoint and stores them one by one, each in its own."""
    url = f"sqlite:///{tmp_path / 'runs.db'}"
    engine = make_engine(url)
    upgrade(engine)
    run_id = create_run(engine, tiny_config(iterations=1, candidates=3))
    if fault == "no model":
        dispatcher: ScriptedDispatcher = SecondCandidateWithoutAModel(
            engine, costs, report=report_costs, workers=3
        )
        raised = "a training returned no model"
    else:
        dispatcher = ScriptedDispatcher(engine, costs, report=report_costs, workers=3)
        raised = "made model"
    coordinator = Coordinator(
        engine, run_id, storage_root=tmp_path / "storage", dispatcher=dispatcher, poll_interval=0
    )
    commits: list[int] = []
    event.listen(engine, "commit", lambda _conn: commits.append(1))
    batches: list[tuple[list[int], int]] = []  # each wait's job ids, and the commits storing them
    store = coordinator.jobs.writer.store

    planted: list[int] = []  # "refused when settled": the model put on slot 1's row

    def counted(outcomes: Any) -> Any:
        slot_1 = [j.job_id for j, _ in outcomes if (j.kind, j.slot) == (JobKind.CANDIDATE, 1)]
        if fault != "no model" and slot_1:
            # Behind the coordinator's back, slot 1's row names a model: the contract refuses
            # to settle it with another, in the wait's bulk savepoint and then one by one.
            with session_scope(engine) as session:
                pool = select(Model.id).where(Model.origin == ModelOrigin.POOL)
                novice = session.scalars(pool).first()
                assert novice is not None
                session.execute(update(Job).where(Job.id == slot_1[0]).values(model_id=novice))
                planted.append(novice)
        before = len(commits)
        try:
            return store(outcomes)
        finally:
            batches.append((sorted(o.key for _, o in outcomes), len(commits) - before))

    coordinator.jobs.writer.store = counted  # type: ignore[method-assign]
    finished: list[tuple[int, bool]] = []
    job_finished = coordinator.observer.job_finished

    def observed(key: int, label: str, *, ok: bool, message: str = "") -> None:
        finished.append((key, ok))
        job_finished(key, label, ok=ok, message=message)

    coordinator.observer.job_finished = observed  # type: ignore[method-assign]
    with pytest.raises(StoredStateError, match=raised):
        coordinator.drive()
    with session_scope(engine) as session:
        candidates = {
            j.slot: j for j in session.scalars(select(Job).where(Job.kind == JobKind.CANDIDATE))
        }
        assert {s: j.state for s, j in candidates.items()} == {
            0: JobState.DONE,
            1: JobState.RUNNING,  # as it was: its outcome was not stored
            2: JobState.DONE,
        }
        assert candidates[1].finished_at is None
        assert candidates[1].model_id == (planted[0] if planted else None)
        made = {m.job_id for m in session.scalars(select(Model).where(Model.origin == "candidate"))}
        assert made == {candidates[0].id, candidates[2].id}
    assert (candidates[0].id, True) in finished and (candidates[2].id, True) in finished
    assert candidates[1].id not in {key for key, _ in finished}
    # One wait brought the three candidates back, and one commit stored two of them.
    assert (sorted(j.id for j in candidates.values()), 1) in batches
    assert all(count == 1 for _, count in batches)


def test_a_wait_s_new_models_are_stored_in_statements_for_them_all(tmp_path: Path) -> None:
    """The hot path of a stage (docs/BENCHMARKS.md, "Scale"): the trainings one wait returns
    are stored in one statement of each kind for them all: a savepoint, the highest model id,
    the models inserted and their ids read, their episodes and arrays, their descriptions (once
    the scales are known: not for the pool's novices), the jobs settled by one conditional
    UPDATE in a savepoint of its own (`db.lifecycle.settle_jobs`), the release; no job is read.
    Each job then names the model it made, with its own episodes."""
    url = f"sqlite:///{tmp_path / 'runs.db'}"
    engine = make_engine(url)
    upgrade(engine)
    config = tiny_config(iterations=1, candidates=6)
    run_id = create_run(engine, config)
    dispatcher = ScriptedDispatcher(engine, costs, report=report_costs, workers=6)
    coordinator = Coordinator(
        engine, run_id, storage_root=tmp_path / "storage", dispatcher=dispatcher, poll_interval=0
    )
    statements: list[str] = []
    event.listen(engine, "before_cursor_execute", lambda _c, _cur, sql, *_: statements.append(sql))
    per_wait: dict[int, int] = {}  # trainings in a wait -> statements storing them
    store = coordinator.jobs.writer.store

    read_in_waits: list[str] = []

    def counted(outcomes: Any) -> Any:
        before = len(statements)
        stored = store(outcomes)
        if all(job.kind.trains for job, _ in outcomes):
            per_wait[len(outcomes)] = len(statements) - before
            read_in_waits.extend(statements[before:])
        return stored

    coordinator.jobs.writer.store = counted  # type: ignore[method-assign]
    assert coordinator.drive() == RunState.DONE
    assert per_wait == {3: 10, 6: 11}  # the 3 novices, the 6 candidates: each in one wait
    assert not [sql for sql in read_in_waits if "FROM jobs" in sql]  # no job row is read
    with session_scope(engine) as session:
        trained = session.scalars(select(Job).where(Job.kind.in_(["pool_init", "candidate"])))
        for job in trained:
            model = session.get(Model, job.model_id)
            assert model is not None and model.job_id == job.id and model.seed == job.seed
            table = episodes_of(session, [model.id], config.env_id)
            scripted = costs(str(job.kind), job.iteration, job.slot, tuple(job.spec["eval_seeds"]))
            assert table.cost_columns(("time",))[:, 0].tolist() == [c["time"] for c in scripted]


def test_a_broken_batched_store_falls_back_to_one_by_one_and_says_so(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """A fault of the batched path that no outcome causes (here any error of
    `_store_new_models`) leaves no job unsettled: each outcome is stored alone, and a warning
    says the batch failed, since every wait then pays the slow path."""

    def broken(*_: Any) -> Any:
        raise TypeError("the batched path broke")

    monkeypatch.setattr(outcomes_module, "_store_new_models", broken)
    config = tiny_config(iterations=1, candidates=3)
    url, _, _ = _drive(tmp_path, config)
    with session_scope(make_engine(url)) as session:
        trained = session.scalars(select(Job).where(Job.kind.in_(["pool_init", "candidate"])))
        assert {job.state for job in trained} == {JobState.DONE}
        assert session.scalars(select(Run)).one().state == RunState.DONE
    batches = [r.getMessage() for r in caplog.records if "in one batch failed" in r.getMessage()]
    assert batches and all("the batched path broke" in m for m in batches)


@pytest.mark.parametrize("where", ["inside a savepoint", "at the commit"])
def test_a_database_error_stores_none_of_the_wait_and_remembers_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, where: str
) -> None:
    """A database error is not one outcome's: raised inside the new models' savepoint it is
    not taken for a bad outcome (no one-by-one retry), and at the commit it leaves none of the
    wait stored; either way the feature store remembers no model of that wait."""
    url = f"sqlite:///{tmp_path / 'runs.db'}"
    engine = make_engine(url)
    upgrade(engine)
    run_id = create_run(engine, tiny_config(iterations=1, candidates=3))
    dispatcher = ScriptedDispatcher(engine, costs, report=report_costs, workers=3)
    coordinator = Coordinator(
        engine, run_id, storage_root=tmp_path / "storage", dispatcher=dispatcher, poll_interval=0
    )
    store = coordinator.jobs.writer.store
    one_by_one: list[int] = []  # the candidates stored one by one, each in its own savepoint
    stored_alone = outcomes_module.OutcomeWriter._store

    def counted(self: Any, session: Any, row: Job, job: Any, *args: Any) -> Any:
        if job.kind == JobKind.CANDIDATE:
            one_by_one.append(row.id)
        return stored_alone(self, session, row, job, *args)

    monkeypatch.setattr(outcomes_module.OutcomeWriter, "_store", counted)

    def failing(outcomes: Any) -> Any:
        if any(job.kind == JobKind.CANDIDATE for job, _ in outcomes):
            if where == "at the commit":
                failpoints._fail_next_commit("database is locked")
            else:
                broken = exc.OperationalError("INSERT", None, Exception("disk I/O error"))

                def raising(*_: Any) -> Any:
                    raise broken

                monkeypatch.setattr(outcomes_module, "_store_new_models", raising)
        return store(outcomes)

    coordinator.jobs.writer.store = failing  # type: ignore[method-assign]
    with pytest.raises(exc.OperationalError):
        coordinator.drive()
    assert one_by_one == []
    with session_scope(engine) as session:
        candidates = session.scalars(select(Job).where(Job.kind == JobKind.CANDIDATE)).all()
        assert {j.state for j in candidates} == {JobState.RUNNING}
        made = set(session.scalars(select(Model.id)))
    assert set(coordinator.features._cache) <= made

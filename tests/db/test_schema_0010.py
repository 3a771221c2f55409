"""Schema 0010, on every backend: what holds nothing is SQL's NULL, a run without a result has no
`result_kind`, and the view `selection_decisions` gives a candidate the selection episodes its
learner contest compared it on, beside all those stored for its model (more where the chosen
one was tested again later, as the incumbent of a best-so-far comparison)."""

from __future__ import annotations

from typing import Any

from sqlalchemy import JSON, Engine, Row, column, insert, table, text, update

from db import lifecycle
from db import repository as repo
from db.engine import make_engine, session_scope
from db.lifecycle import NewJob
from db.models import Iteration, Job, Model, Run
from db.schema import upgrade
from db.states import IterationState, JobKind, ModelOrigin, RunState

ENV = "CursorPointing-v0"
CONTEST = 25
LATER = 15
"""the chosen candidate's re-test at iteration 1, against the next iteration's learner"""


def _episodes(model_id: int, count: int) -> list[dict[str, Any]]:
    return [
        {
            "model_id": model_id,
            "env_id": ENV,
            "seed": 100 + i,
            "seed_index": i,
            "purpose": "selection",
            "length": 50,
            "horizon": 50,
            "env_return": 1.0,
            "outcome": "time_limit",
            "costs": {"time": 1.0},
        }
        for i in range(count)
    ]


def _run(engine: Engine, iteration: dict[str, Any], stored: tuple[int, int]) -> list[Row[Any]]:
    """A run of two done candidates at iteration 0, the second chosen, their models holding
    `stored` selection episodes; `iteration`: the iteration row's other columns. Returns the
    view's rows of the run (candidate, its contest's episodes, those stored, chosen)."""
    with session_scope(engine) as s:
        run = Run(config={"eval_episodes": 5}, seed=0, env_id=ENV, features=["time"], versions={})
        run.state = RunState.RUNNING
        s.add(run)
        s.flush()
        new = [NewJob(slot, 100 + slot, {"k": slot}, f"key-{slot}") for slot in (0, 1)]
        jobs = lifecycle.add_jobs(s, run.id, kind=JobKind.CANDIDATE, iteration=0, jobs=new)
        models = []
        for job, count in zip(jobs, stored, strict=True):
            model = Model(
                run_id=run.id, job_id=job.id, origin=ModelOrigin.CANDIDATE, algo="ppo",
                env_id=ENV, weights={}, seed=job.seed, timesteps=1,
                artifact_hash=f"{run.id}{job.slot}".ljust(64, "0"), artifact_path="/nowhere",
            )  # fmt: skip
            s.add(model)
            s.flush()
            # Behind the contract's back, as a stored done job has it: the view reads model_id.
            s.execute(update(Job).where(Job.id == job.id).values(model_id=model.id))
            repo.add_episodes(s, _episodes(model.id, count))
            models.append(model.id)
        s.add(
            Iteration(
                run_id=run.id, index=0, weights={"time": 1.0}, alphas={"time": 1.0}, eta=1.0,
                chosen_model_id=models[1], **iteration,
            )
        )  # fmt: skip
        run_id = run.id
    with engine.connect() as conn:
        return list(
            conn.execute(
                text(
                    "SELECT candidate, selection_episodes, stored_selection_episodes, chosen"
                    " FROM selection_decisions WHERE run_id = :r ORDER BY candidate"
                ),
                {"r": run_id},
            )
        )


def test_a_candidate_tested_again_later_keeps_its_contests_count(url: str) -> None:
    engine = make_engine(url)
    upgrade(engine)
    updated = {"state": IterationState.UPDATED, "gamma": 0.5, "chosen_episodes": CONTEST}
    contest = {"selection_episodes": {"0": CONTEST, "1": CONTEST}}
    rows = _run(engine, {**updated, **contest}, (CONTEST, CONTEST + LATER))
    assert [tuple(r) for r in rows] == [(0, CONTEST, CONTEST, 0), (1, CONTEST, CONTEST + LATER, 1)]
    # Stored before 0008 (no counts): the fixed rule compared every candidate on eval_episodes.
    rows = _run(engine, {**updated, "selection_episodes": None}, (5, 5 + LATER))
    assert [tuple(r) for r in rows] == [(0, 5, 5, 0), (1, 5, 5 + LATER, 1)]
    # Not decided yet: no contest to count.
    rows = _run(engine, {"state": IterationState.TRAINING}, (5, 5))
    assert [r[1] for r in rows] == [None, None]
    engine.dispose()


def test_a_run_not_done_without_a_result_loses_the_result_kind_0008_gave_it(url: str) -> None:
    engine = make_engine(url)
    upgrade(engine, revision="0007")
    runs = table(
        "runs",
        *(column(c) for c in ("id", "state", "seed", "env_id", "created_at", "updated_at")),
        *(column(c, JSON) for c in ("config", "features", "versions", "result")),
    )
    now = "2026-12-24 00:00:00"
    common = {"seed": 0, "env_id": ENV, "config": {}, "features": [], "versions": {}}
    with engine.begin() as conn:  # as 0007 wrote them: a None result is the JSON value null
        for run_id, state, result in (
            (1, "done", {"model": 3}),
            (2, "interrupted", None),
            (3, "done", None),  # done without a result (no report episodes): best_so_far
        ):
            row = {"id": run_id, "state": state, "result": result, **common}
            conn.execute(insert(runs).values(created_at=now, updated_at=now, **row))
    upgrade(engine, revision="0009")
    assert _result_kinds(engine) == ["best_so_far"] * 3  # 0008's, for all
    upgrade(engine)
    assert _result_kinds(engine) == ["best_so_far", None, "best_so_far"]
    with engine.connect() as conn:  # the JSON null became SQL's NULL
        nulls = text("SELECT id FROM runs WHERE result IS NULL ORDER BY id")
        assert conn.execute(nulls).scalars().all() == [2, 3]
    engine.dispose()


def test_a_none_is_written_as_sql_null(url: str) -> None:
    engine = make_engine(url)
    upgrade(engine)
    with session_scope(engine) as s:
        s.add(Run(config={}, seed=0, env_id=ENV, features=[], versions={}, result=None))
    with engine.connect() as conn:
        nulls = "SELECT count(*) FROM runs WHERE result IS NULL AND final_choice IS NULL"
        assert conn.execute(text(nulls)).scalar_one() == 1
    engine.dispose()


def _result_kinds(engine: Engine) -> list[str | None]:
    with engine.connect() as conn:
        return list(conn.execute(text("SELECT result_kind FROM runs ORDER BY id")).scalars())

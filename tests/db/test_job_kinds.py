"""One meaning per job kind (migration 0009): a database written before it upgrades to the kinds
that say what each job does, and the storage refuses a job whose spec disagrees with its kind."""

from __future__ import annotations

import pytest
from alembic import command
from sqlalchemy import JSON, column, insert, select, table

from db.engine import make_engine, session_scope
from db.lifecycle import JobKindError, NewJob, add_jobs
from db.models import Job, Run
from db.schema import _alembic_config, upgrade
from db.states import JobKind, RunState

TRAINS = {"env_id": "e", "algo": "ppo", "eval_seeds": [1], "parent_model_id": None}
EVALUATES = {"env_id": "e", "evaluate_only": True, "eval_seeds": [1], "parent_model_id": 1}
# (kind, iteration, slot, spec) as 0008 wrote them -> the kind after 0009
BEFORE = [
    ("pool_init", -1, 0, TRAINS, "pool_init"),
    ("pool_init", -1, 1, EVALUATES, "demonstrator"),
    ("report", -1, 0, EVALUATES, "pool_report"),
    ("report", 0, 0, EVALUATES, "report"),
    ("candidate", 0, 0, TRAINS, "candidate"),
    ("selection", 0, 0, EVALUATES, "selection"),
]


def _kinds(url: str) -> list[str]:
    with make_engine(url).connect() as conn:
        return [
            str(k)
            for (k,) in conn.execute(
                select(column("kind")).select_from(table("jobs")).order_by(column("id"))
            )
        ]


def test_a_database_at_0008_upgrades_to_one_kind_per_meaning_and_back(url: str) -> None:
    engine = make_engine(url)
    upgrade(engine, revision="0008")
    runs = table(
        "runs",
        *(column(c) for c in ("id", "state", "seed", "env_id")),
        column("config", JSON),
        column("features", JSON),
        column("versions", JSON),
        column("created_at"),
        column("updated_at"),
    )
    jobs = table(
        "jobs",
        *(column(c) for c in ("run_id", "kind", "iteration", "slot", "seed")),
        column("spec", JSON),
        column("state"),
        column("attempts"),
        column("created_at"),
    )
    now = "2026-12-24 00:00:00"
    with engine.begin() as conn:
        conn.execute(
            insert(runs),
            [
                {
                    "id": 1,
                    "state": "running",
                    "seed": 0,
                    "env_id": "e",
                    "config": {},
                    "features": [],
                    "versions": {},
                    "created_at": now,
                    "updated_at": now,
                }
            ],
        )
        conn.execute(
            insert(jobs),
            [
                {
                    "run_id": 1,
                    "kind": k,
                    "iteration": t,
                    "slot": s,
                    "seed": 0,
                    "spec": spec,
                    "state": "pending",
                    "attempts": 0,
                    "created_at": now,
                }
                for k, t, s, spec, _ in BEFORE
            ],
        )
    upgrade(engine)
    assert _kinds(url) == [after for *_, after in BEFORE]
    with session_scope(engine) as session:  # the ORM reads every stored kind as a JobKind
        assert [j.kind.trains for j in session.scalars(select(Job).order_by(Job.id))] == [
            True,
            False,
            False,
            False,
            True,
            False,
        ]
    config = _alembic_config()
    with engine.begin() as conn:
        config.attributes["connection"] = conn
        command.downgrade(config, "0008")
    assert _kinds(url) == [before for before, *_ in BEFORE]


@pytest.mark.parametrize("kind", list(JobKind))
def test_a_job_whose_spec_disagrees_with_its_kind_is_refused(url: str, kind: JobKind) -> None:
    engine = make_engine(url)
    upgrade(engine)
    with session_scope(engine) as session:
        run = Run(state=RunState.CREATED, config={}, seed=0, env_id="e", features=[], versions={})
        session.add(run)
        session.flush()
        # The stored specs of `workers.specs.JobSpec.to_json`, a training's and an evaluation's.
        wrong = NewJob(0, 0, EVALUATES if kind.trains else TRAINS, "key")
        with pytest.raises(JobKindError, match=str(kind)):
            add_jobs(session, run.id, kind=kind, iteration=0, jobs=[wrong])
        right = NewJob(0, 0, TRAINS if kind.trains else EVALUATES, "key")
        assert [
            j.kind for j in add_jobs(session, run.id, kind=kind, iteration=0, jobs=[right])
        ] == [kind]

"""D and R from the stored pool events (`repository.pool_and_reference`, one replay), on every
backend: the same members as replaying for each (`pool_members`, `reference_members`)."""

from __future__ import annotations

from sqlalchemy.orm import Session

from db.engine import make_engine, session_scope
from db.models import Model, Run
from db.repository import add_pool_event, pool_and_reference, pool_members, reference_members
from db.schema import upgrade
from db.states import ModelOrigin, PoolEventKind
from db.values import Member


def _models(session: Session, run: Run, count: int) -> list[int]:
    models = [
        Model(
            run_id=run.id,
            origin=ModelOrigin.POOL,
            algo="ppo",
            env_id="x",
            weights={},
            seed=i,
            timesteps=1,
            artifact_hash=f"{i:064d}",
            artifact_path="/nowhere",
        )
        for i in range(count)
    ]
    session.add_all(models)
    session.flush()
    return [m.id for m in models]


def test_one_replay_gives_d_and_r(url: str) -> None:
    engine = make_engine(url)
    upgrade(engine)
    with session_scope(engine) as session:
        run = Run(config={}, seed=0, env_id="x", features=["a"], versions={})
        session.add(run)
        session.flush()
        a, b, c, d = _models(session, run, 4)
        events = [
            (-1, Member(b, 1), PoolEventKind.JOIN),
            (-1, Member(a, 0), PoolEventKind.JOIN),
            (0, Member(c, 2), PoolEventKind.JOIN),
            (0, Member(a, 0), PoolEventKind.LEAVE),
            (2, Member(d, 4), PoolEventKind.JOIN),
        ]
        for iteration, member, event in events:
            add_pool_event(
                session, run_id=run.id, iteration=iteration, member=member, event=event, reason=""
            )
        run_id = run.id
    with session_scope(engine) as session:
        pool, reference = pool_and_reference(session, run_id)
        assert pool == [Member(b, 1), Member(c, 2), Member(d, 4)]
        assert reference == [Member(a, 0), Member(b, 1)]
        assert (pool, reference) == (
            pool_members(session, run_id),
            reference_members(session, run_id),
        )
        assert pool_members(session, run_id, after_iteration=0) == [Member(b, 1), Member(c, 2)]

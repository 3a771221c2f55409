"""The coordinator's state machine, driven in-process (no Ray) on the small test environment."""

from __future__ import annotations

import itertools
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from sqlalchemy import func, select, text

from db.engine import make_engine, session_scope
from db.models import Episode, Iteration, Job, Model, PoolEvent, Run, SupportSet
from db.repository import RunLockedError, acquire_lock, pool_members, reference_members
from db.schema import upgrade
from minsub_core import minsub_update
from orchestrator.config import ExperimentConfig
from orchestrator.coordinator import Coordinator, create_run
from tests.support import InlineDispatcher, drive_inline, final_state, tiny_config


def drive(url: str, config: ExperimentConfig, tmp: Path, dispatcher: Any = None) -> tuple[int, str]:
    return drive_inline(url, config, tmp / "storage", dispatcher)


def test_run_reaches_the_end_and_records_every_iteration(db_url: str, tmp_path: Path) -> None:
    config = tiny_config()
    run_id, state = drive(db_url, config, tmp_path)
    assert state == "done"
    engine = make_engine(db_url)
    with session_scope(engine) as s:
        run = s.get(Run, run_id)
        assert run is not None and run.scales is not None and len(run.scales) == 3
        iterations = list(s.scalars(select(Iteration).order_by(Iteration.index)))
        assert [it.index for it in iterations] == [0, 1, 2]
        assert all(it.state == "updated" for it in iterations)
        # w_{t+1} of one iteration is w_t of the next, and sums to sum(w0) = K.
        for before, after in itertools.pairwise(iterations):
            assert after.weights == before.weights_next
            assert after.alphas == before.alphas_next
        for it in iterations:
            assert sum(it.weights_next.values()) == pytest.approx(3.0)
            assert it.best_model_id is not None
        assert run.best_model_id == iterations[-1].best_model_id
        jobs = list(s.scalars(select(Job)))
        assert all(j.state == "done" and j.attempts == 1 for j in jobs)
        kinds = Counter(j.kind for j in jobs)
        # 3 novices, 2 candidates per iteration; reports: R's, each chosen learner's, the result's
        assert kinds == {"pool_init": 3, "candidate": 3 * 2, "pool_report": 3, "report": 3 + 1}
        purposes = dict(
            s.execute(select(Episode.purpose, func.count()).group_by(Episode.purpose)).all()
        )
        # 3 selection episodes per trained model; 4 report episodes for R and the result model
        # (2 from its iteration's report, 2 from the result's), 2 for the other learners
        assert purposes == {"selection": 9 * 3, "report": 3 * 4 + 4 + 2 * 2}
        for it in iterations:
            assert it.report_episodes == 2 and it.report_gamma is not None
        assert run.result is not None and run.result["report_episodes"] == 4
        assert run.result["model"] == run.best_model_id
        # warm start: iteration t+1's candidates start from iteration t's chosen learner
        for before, after in itertools.pairwise(iterations):
            assert after.parent_model_id == before.chosen_model_id


def test_the_stored_update_is_the_pure_update_of_the_stored_inputs(
    db_url: str, tmp_path: Path
) -> None:
    config = tiny_config(iterations=1, augmentation=False)
    run_id, _ = drive(db_url, config, tmp_path)
    engine = make_engine(db_url)
    with session_scope(engine) as s:
        run = s.get(Run, run_id)
        assert run is not None and run.scales is not None
        it = s.scalars(select(Iteration)).one()
        names = run.features
        members = pool_members(s, run_id)
        models = {m.id: m for m in s.scalars(select(Model))}
        demos = np.array([[models[m.model_id].features[f] for f in names] for m in members])
        learner = np.array([it.learner_features[f] for f in names])
        update = minsub_update(
            t=0,
            learner=learner,
            demos=demos,
            alpha=np.ones(3),
            w=np.ones(3),
            w0=np.ones(3),
            reference=demos,
            params=Coordinator(
                engine, run_id, storage_root=tmp_path, dispatcher=InlineDispatcher()
            ).params,
        )
        assert it.subdominance == pytest.approx(update.J, rel=1e-12)
        assert [it.weights_next[f] for f in names] == pytest.approx(
            update.w_next.tolist(), rel=1e-12
        )
        assert [it.alphas_next[f] for f in names] == pytest.approx(
            update.alpha_next.tolist(), rel=1e-12
        )
        assert it.gamma == update.gamma
        n_sv = s.scalar(text("SELECT count(*) FROM support_vectors"))
        assert n_sv == sum(s.scalars(select(SupportSet.count)))
        assert n_sv == int(update.support.sum())


def test_two_runs_with_one_seed_decide_the_same_things(tmp_path: Path) -> None:
    config = tiny_config(iterations=2)
    first_url, second_url = (f"sqlite:///{tmp_path / n}.db" for n in ("a", "b"))
    a, _ = drive(first_url, config, tmp_path / "a")
    b, _ = drive(second_url, config, tmp_path / "b")
    assert final_state(first_url, a) == final_state(second_url, b)


def test_augmentation_keeps_the_pool_size_and_records_why(db_url: str, tmp_path: Path) -> None:
    config = tiny_config(iterations=2, augmentation=True)
    run_id, _ = drive(db_url, config, tmp_path)
    engine = make_engine(db_url)
    with session_scope(engine) as s:
        assert len(reference_members(s, run_id)) == 3
        for t in (0, 1):
            assert len(pool_members(s, run_id, after_iteration=t)) == 3
        events = list(
            s.scalars(select(PoolEvent).where(PoolEvent.iteration >= 0).order_by(PoolEvent.id))
        )
        assert [e.event for e in events] == ["join", "leave", "join", "leave"]
        assert all(e.reason for e in events)
        assert "largest weighted cost" in events[1].reason


def test_trajectories_mode_has_one_demonstration_per_episode(db_url: str, tmp_path: Path) -> None:
    config = tiny_config(iterations=1, demonstrations="trajectories", augmentation=False)
    _run_id, state = drive(db_url, config, tmp_path)
    assert state == "done"
    engine = make_engine(db_url)
    with session_scope(engine) as s:
        rows = s.execute(text("SELECT demonstration, seed_index FROM support_vectors")).all()
        demos = {demonstration for demonstration, _ in rows}
        seed_indices = {seed_index for _, seed_index in rows}
    assert max(demos) < 3 * 3  # N = P x M
    assert seed_indices <= {0, 1, 2}


def test_a_failing_training_is_retried_then_failed_with_its_traceback(
    db_url: str, tmp_path: Path
) -> None:
    # candidate jobs are ids 4 and 5 (after the 3 novices); job 4 always fails
    dispatcher = InlineDispatcher(fail=lambda key, attempt: key == 4)
    config = tiny_config(iterations=1, max_attempts=2, min_candidates=1)
    _, state = drive(db_url, config, tmp_path, dispatcher)
    assert state == "done"
    assert dispatcher.executions.count(4) == 2
    engine = make_engine(db_url)
    with session_scope(engine) as s:
        job = s.get(Job, 4)
        assert job is not None and job.state == "failed" and job.attempts == 2
        assert job.error == "FloatingPointError: NaN in the policy loss (injected by the test)"
        assert (
            job.traceback and job.traceback.startswith("Traceback") and "diverge" in job.traceback
        )
        # What the training printed and warned before it raised is kept with the traceback.
        assert job.log_tail is not None
        assert "rollout 3: mean reward -inf" in job.log_tail
        assert "RuntimeWarning: the policy's log-std overflowed" in job.log_tail
        it = s.scalars(select(Iteration)).one()
        assert it.n_candidates_done == 1 and it.chosen_candidate == 1


def test_too_few_candidates_fail_the_run_and_resume_after_the_fix(
    db_url: str, tmp_path: Path
) -> None:
    broken = InlineDispatcher(fail=lambda key, attempt: key in (4, 5))
    config = tiny_config(iterations=1, max_attempts=1, min_candidates=1)
    run_id, state = drive(db_url, config, tmp_path, broken)
    assert state == "failed"
    engine = make_engine(db_url)
    with session_scope(engine) as s:
        run = s.get(Run, run_id)
        assert run is not None and "min_candidates" in (run.message or "")
    fixed = Coordinator(
        engine,
        run_id,
        storage_root=tmp_path / "storage",
        dispatcher=InlineDispatcher(),
        poll_interval=0.0,
    )
    assert fixed.drive() == "done"


def test_a_second_coordinator_is_refused_while_the_first_heartbeat_is_fresh(
    db_url: str, tmp_path: Path
) -> None:
    engine = make_engine(db_url)
    upgrade(engine)
    run_id = create_run(engine, tiny_config())
    with session_scope(engine) as s:
        acquire_lock(s, run_id, "other-host:1234")
    with pytest.raises(RunLockedError, match="another coordinator"):
        Coordinator(
            engine, run_id, storage_root=tmp_path / "storage", dispatcher=InlineDispatcher()
        ).drive()

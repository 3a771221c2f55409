"""Held-out report episodes (ALGORITHM.md section 7.1): what is reported is measured on seeds no
decision reads."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import func, select

from db.engine import make_engine, session_scope
from db.models import Episode, Iteration, Job, Model, Run
from orchestrator import config as config_mod
from orchestrator.config import ConfigError
from orchestrator.coordinator import Coordinator
from orchestrator.held_out import mean_ci95, rate_ci95
from orchestrator.loading import build_config
from orchestrator.seeding import eval_seeds, report_seeds
from tests.support import InlineDispatcher, drive_inline, final_state, tiny_config


def test_no_decision_depends_on_the_report_episodes(tmp_path: Path) -> None:
    few = tiny_config(report_episodes=1, final_report_episodes=2)
    many = tiny_config(report_episodes=3, final_report_episodes=7)
    states = []
    for name, config in (("few", few), ("many", many)):
        url = f"sqlite:///{tmp_path / name}.db"
        run_id, state = drive_inline(url, config, tmp_path / name)
        assert state == "done"
        states.append(final_state(url, run_id))
        with session_scope(make_engine(url)) as s:
            run = s.get(Run, run_id)
            assert run is not None and run.result is not None
            # Not vacuous: each run did evaluate its report episodes, as many as it asked for.
            assert run.result["report_episodes"] == config.final_report_episodes
            reports = s.scalars(select(Iteration.report_episodes)).all()
            assert reports == [config.report_episodes] * config.iterations
    assert states[0] == states[1]


def test_report_seeds_are_disjoint_from_selection_seeds_and_stored(
    db_url: str, tmp_path: Path
) -> None:
    config = tiny_config(iterations=1)
    run_id, _ = drive_inline(db_url, config, tmp_path)
    with session_scope(make_engine(db_url)) as s:
        seeds = {
            purpose: set(s.scalars(select(Episode.seed).where(Episode.purpose == purpose)))
            for purpose in ("selection", "report")
        }
        assert seeds["selection"] == set(eval_seeds(config.seed, config.eval_episodes))
        assert seeds["report"] == set(report_seeds(config.seed, config.final_report_episodes))
        assert not seeds["selection"] & seeds["report"]
        # A report job trains nothing: it names the model it evaluated, which has no new row.
        reports = s.scalars(select(Job).where(Job.kind.in_(["report", "pool_report"]))).all()
        assert {j.kind for j in reports} == {"report", "pool_report"}
        trained = s.scalar(select(func.count()).select_from(Model).where(Model.run_id == run_id))
        assert trained == len(config.pool.novices) + config.candidates
        assert {j.model_id for j in reports} <= set(s.scalars(select(Model.id)))


def test_a_resumed_run_reuses_its_report_jobs(db_url: str, tmp_path: Path) -> None:
    """The same config again in the same database repeats no training and no evaluation."""
    config = tiny_config(iterations=1)
    first, _ = drive_inline(db_url, config, tmp_path)
    second, state = drive_inline(db_url, config, tmp_path)
    assert state == "done"
    with session_scope(make_engine(db_url)) as s:
        jobs = s.scalars(select(Job).where(Job.run_id == second)).all()
        assert all(j.reused_job_id is not None for j in jobs)
        results = [s.scalars(select(Run.result).where(Run.id == r)).one() for r in (first, second)]
        assert results[0] is not None and results[1] is not None
        # the same numbers, each naming its own run's model
        assert results[0] | {"model": None} == results[1] | {"model": None}


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"report_episodes": -1}, "report_episodes"),
        ({"final_report_episodes": 0}, "final_report_episodes"),
        ({"report_episodes": 30, "final_report_episodes": 20}, "exceeds final_report_episodes"),
    ],
)
def test_bad_report_settings_are_refused(overrides: dict[str, int], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        build_config(preset="smoke", overrides=overrides)


def test_report_seeds_that_would_collide_are_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(config_mod, "report_seeds", lambda seed, n: eval_seeds(seed, n))
    with pytest.raises(ConfigError, match="report seeds collide with selection seeds"):
        build_config(preset="smoke")


def test_the_intervals_cover_what_they_should() -> None:
    rng = np.random.default_rng(0)
    values = rng.normal(10.0, 2.0, size=100)
    low, high = mean_ci95(values, seed=1)
    assert low < values.mean() < high and high - low < 1.5  # about 4 standard errors wide
    assert mean_ci95(values, seed=1) == (low, high)  # seeded: reproducible
    assert mean_ci95(np.full(5, 3.0), seed=1) == (3.0, 3.0)
    # Wilson: 0 events of 100 still leaves an upper bound above 0 (about 3.7 %)
    zero_low, zero_high = rate_ci95(0, 100)
    assert zero_low == pytest.approx(0.0, abs=1e-12) and 0.03 < zero_high < 0.04
    half_low, half_high = rate_ci95(50, 100)
    assert half_low < 0.5 < half_high and half_high - 0.5 == pytest.approx(0.5 - half_low)


def test_a_report_that_fails_for_good_fails_the_run_and_resume_retries_it(
    db_url: str, tmp_path: Path
) -> None:
    # jobs 1-3 are the novices, 4-5 iteration 0's candidates, 6-8 R's report jobs
    broken = InlineDispatcher(fail=lambda key, attempt: key == 6)
    config = tiny_config(iterations=1, max_attempts=1)
    run_id, state = drive_inline(db_url, config, tmp_path, broken)
    assert state == "failed"
    engine = make_engine(db_url)
    with session_scope(engine) as s:
        run = s.get(Run, run_id)
        assert run is not None and run.result is None
        assert run.message is not None and "report job(s) failed" in run.message
        failed = s.get(Job, 6)
        assert failed is not None and failed.kind == "pool_report" and failed.state == "failed"
        # Everything else was decided: the iteration is updated, its own report stored.
        assert s.scalars(select(Iteration.state)).all() == ["updated"]
    fixed = InlineDispatcher()
    state = Coordinator(
        engine, run_id, storage_root=tmp_path, dispatcher=fixed, poll_interval=0.0
    ).drive()
    assert state == "done" and fixed.executions == [6]
    with session_scope(engine) as s:
        run = s.get(Run, run_id)
        assert run is not None and run.result is not None and run.message is None
        job = s.get(Job, 6)
        assert job is not None and job.state == "done" and job.error is None

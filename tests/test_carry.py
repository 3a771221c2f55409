"""results/carry.py: the artifacts an unfinished run needs, carried to an empty storage."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from sqlalchemy import select, update

from db.engine import make_engine, session_scope
from db.models import Job, Model, Run
from db.schema import upgrade
from db.states import JobKind, JobState
from orchestrator.artifacts import ArtifactDamagedError, read_artifact
from orchestrator.coordinator import Coordinator, create_run
from results import campaign, carry
from tests.orchestrator.scripted import ScriptedDispatcher
from tests.orchestrator.test_tracking import costs, report_costs
from tests.support import tiny_config


def test_save_and_restore_carry_exactly_what_the_jobs_not_done_need(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'campaign' / 'results.db'}"
    (tmp_path / "campaign").mkdir()
    engine = make_engine(url)
    upgrade(engine)
    run_id = create_run(engine, tiny_config(iterations=1, candidates=2))
    dispatcher = ScriptedDispatcher(engine, costs, report=report_costs, workers=2)
    Coordinator(
        engine, run_id, storage_root=tmp_path / "storage", dispatcher=dispatcher, poll_interval=0
    ).drive()
    with session_scope(engine) as session:
        # As if the run stopped before one candidate's report ran.
        report = session.scalars(
            select(Job).where(Job.kind == JobKind.REPORT, Job.iteration >= 0).limit(1)
        ).one()
        parent = report.spec["parent_model_id"]
        session.execute(update(Job).where(Job.id == report.id).values(state=JobState.PENDING))
        models = {m.id: (m.artifact_hash, Path(m.artifact_path)) for m in session.scalars(
            select(Model).where(Model.run_id == run_id)
        )}  # fmt: skip
    digest, _ = models[parent]
    folder = tmp_path / "carry"
    (folder / f"run-{run_id}" / "models").mkdir(parents=True)
    stale = folder / f"run-{run_id}" / "models" / "0000.zip"
    stale.write_bytes(b"needed no longer")
    saved, left_out = carry.save(url, run_id, folder)
    assert ([p.name for p in saved], left_out) == ([f"{digest}.zip"], [])
    assert sorted(p.name for p in (folder / f"run-{run_id}" / "models").iterdir()) == [
        f"{digest}.zip"
    ]
    # A fresh machine: the old storage is gone; restore puts the one artifact, checked, into
    # the new storage, where the resume finds it by hash: the report runs, nothing trains.
    shutil.rmtree(tmp_path / "storage")
    fresh = tmp_path / "fresh"
    restored = (fresh / f"run-{run_id}" / "models" / f"{digest}.zip").resolve()
    assert carry.restore(run_id, folder, fresh) == [restored]
    dispatcher = ScriptedDispatcher(engine, costs, report=report_costs, workers=2)
    Coordinator(
        engine, run_id, storage_root=fresh, dispatcher=dispatcher, poll_interval=0
    ).jobs.run([report.id])
    assert [s.key for s in dispatcher.submissions] == [report.id]
    with session_scope(engine) as session:
        assert session.get(Job, report.id).state == JobState.DONE  # type: ignore[union-attr]
        assert session.get(Model, parent).artifact_path == str(restored)  # type: ignore[union-attr]
    # The campaign driver restores it into its storage before it resumes a step's run.
    with session_scope(engine) as session:
        session.execute(update(Run).where(Run.id == run_id).values(name="td3-plain/seed=0"))
    step = next(s for s in campaign.second_steps() if s.name == "td3-plain/seed=0")
    driver = campaign.Campaign(tmp_path / "campaign", carry=folder)
    assert campaign._command(driver, step)[:3] == ["minsub-orch", "resume", str(run_id)]
    in_campaign = tmp_path / "campaign" / "storage" / f"run-{run_id}" / "models" / f"{digest}.zip"
    read_artifact(in_campaign, digest)
    # A damaged carried artifact is refused, not restored.
    carried = folder / f"run-{run_id}" / "models" / f"{digest}.zip"
    carried.write_bytes(carried.read_bytes()[:100])
    with pytest.raises(ArtifactDamagedError):
        carry.restore(run_id, folder, tmp_path / "other")
    assert not (tmp_path / "other" / f"run-{run_id}" / "models" / carried.name).exists()
    # Saving where the needed artifact is gone leaves it out, with the reason.
    restored.unlink()
    with session_scope(engine) as session:
        session.execute(update(Job).where(Job.id == report.id).values(state=JobState.PENDING))
    assert carry.save(url, run_id, tmp_path / "again") == (
        [],
        [f"artifact {restored} is missing"],
    )

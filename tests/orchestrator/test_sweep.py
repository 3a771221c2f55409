"""`minsub-orch sweep`: a grid on Ray Tune, one run per point in one database, resumable."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
from sqlalchemy import select
from typer.testing import CliRunner

from cli.app import app
from db.engine import make_engine, make_readonly_engine, session_scope
from db.models import Iteration
from db.repository import get_run
from db.schema import upgrade
from db.states import IterationState, RunState
from orchestrator.artifacts import run_folder
from orchestrator.config import ConfigError
from orchestrator.coordinator import create_run
from orchestrator.sweep import (
    change_text,
    changed_points,
    config_changes,
    drive_point,
    load_sweep,
    point_run,
    tune_callbacks,
)
from orchestrator.tracking import logged_scalars
from tests.support import InlineDispatcher, tiny_config

SWEEP = """
name = "tiny"
preset = "smoke"
workers = 2
concurrent = 1

[base]
iterations = 1
candidate_timesteps = 256
eval_episodes = 3
report_episodes = 2
final_report_episodes = 4
hyperparams = { n_steps = 128, batch_size = 64, n_epochs = 2 }
selection = { max_episodes = 3 }  # the fixed rule

[base.pool]  # the smoke preset's novices, all at the pool's budget (the preset trains one longer)
timesteps = 512
novices = [
    { name = "default", weights = {} },
    { name = "wasteful", weights = { effort = -1.0 } },
    { name = "dawdler", weights = { time = 0.0 } },
]

[grid]
augmentation = [false, true]
"""


def test_every_point_is_validated_before_anything_runs(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text(
        SWEEP.replace("augmentation = [false, true]", 'features = [["time"], ["speed"]]')
    )
    with pytest.raises(ConfigError, match=r"sweep point features=speed: .*'speed'"):
        load_sweep(path)
    path.write_text(SWEEP)
    _, points = load_sweep(path)
    assert [p.label for p in points] == ["augmentation=false", "augmentation=true"]
    assert [p.config.augmentation for p in points] == [False, True]
    assert all(p.config.iterations == 1 and p.config.name == f"tiny/{p.label}" for p in points)


@pytest.mark.slow
def test_a_sweep_runs_each_point_once_and_resumes(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text(SWEEP)
    db = tmp_path / "minsub.db"
    storage = tmp_path / "runs"
    args = ["sweep", str(path), "--db", str(db), "--storage", str(storage)]
    first = CliRunner().invoke(app, [*args, "--tracker", "tensorboard"])
    assert first.exit_code == 0, first.output
    with sqlite3.connect(db) as conn:
        runs = conn.execute("SELECT id, name, state FROM runs ORDER BY id").fetchall()
        jobs = conn.execute("SELECT count(*) FROM jobs").fetchone()
    assert [(name, state) for _, name, state in runs] == [
        ("tiny/augmentation=false", "done"),
        ("tiny/augmentation=true", "done"),
    ]
    # Tune got one result per iteration (iteration 1 of 1), then the run's summary...
    assert tune_history(storage) == {
        "augmentation=false": [(0, None), (None, "done")],
        "augmentation=true": [(0, None), (None, "done")],
    }
    # ...and --tracker logged each run as `launch` does (SB3's logs too, where a run trained:
    # the second reuses every training of the first), and Tune's trials to TensorBoard.
    for run_id, _, _ in runs:
        assert ("minsub/gamma", 0) in logged_scalars(run_folder(storage, run_id) / "tb" / "minsub")
    assert any((run_folder(storage, runs[0][0]) / "tb").glob("job-*/**/events.out.tfevents.*"))
    assert len(list((storage / "tune" / "tiny").glob("*/events.out.tfevents.*"))) == 2
    # The points differ only in augmentation: the second took the first one's novices and its
    # iteration 0 instead of training them again.
    with sqlite3.connect(db) as conn:
        reused = conn.execute(
            "SELECT j.kind, j.iteration FROM jobs j JOIN runs r ON r.id = j.run_id "
            "WHERE j.reused_job_id IS NOT NULL AND r.name = 'tiny/augmentation=true'"
        ).fetchall()
    # (and the held-out reports of the same models: R's and iteration 0's learner's)
    assert {(kind, iteration) for kind, iteration in reused if kind.endswith("report")} == {
        ("pool_report", -1),
        ("report", 0),
    }
    assert {kind for kind, _ in reused} == {"pool_init", "candidate", "pool_report", "report"}
    # The summary has a column per grid key, with the point's value in it (plain text: the
    # output is not a terminal).
    lines = first.stdout.splitlines()
    header = next(i for i, line in enumerate(lines) if line.split()[:2] == ["augmentation", "run"])
    assert [line.split()[0] for line in lines[header + 1 :]] == ["false", "true"]
    # Without --tracker the stored configs differ from the file's only in who watches them:
    # the same runs, resumed (done), and reported to Tune again.
    again = CliRunner().invoke(app, [*args, "--format", "json"])
    assert again.exit_code == 0, again.output
    assert tune_history(storage) == {
        "augmentation=false": [(0, None), (None, "done")],
        "augmentation=true": [(0, None), (None, "done")],
    }
    summary = json.loads(again.stdout)  # the summary alone on standard output
    assert [(r["augmentation"], r["state"]) for r in summary] == [
        ("false", "done"),
        ("true", "done"),
    ]
    with sqlite3.connect(db) as conn:
        assert conn.execute("SELECT count(*) FROM runs").fetchone() == (2,)
        assert conn.execute("SELECT count(*) FROM jobs").fetchone() == jobs


def tune_history(storage: Path) -> dict[str, list[tuple[int | None, str | None]]]:
    """The latest sweep `tiny`'s results as Tune recorded them: by point, (iteration, state) of
    each result (None where a result has no such field)."""
    from ray.tune import ExperimentAnalysis

    analysis = ExperimentAnalysis(str(storage / "tune" / "tiny"))
    history = {}
    for trial in analysis.trials:
        frame = analysis.trial_dataframes[trial.trial_id]
        history[trial.config["point"]["label"]] = [
            (None if pd.isna(index) else int(index), None if pd.isna(state) else str(state))
            for index, state in zip(frame["iteration"], frame["state"], strict=True)
        ]
    return dict(sorted(history.items()))


def test_a_point_reports_each_iteration_once_committed_and_again_on_a_rerun(
    db_url: str, tmp_path: Path
) -> None:
    engine = make_engine(db_url)
    upgrade(engine)
    reader = make_readonly_engine(db_url)
    config = tiny_config(name="s/p", iterations=2)
    reported: list[dict[str, Any]] = []

    def report(metrics: dict[str, Any]) -> None:
        # Another connection sees only what is committed: a report from inside the update's
        # transaction would find the iteration still training.
        with session_scope(reader) as session:
            state = session.scalar(
                select(Iteration.state).where(
                    Iteration.run_id == metrics["run"], Iteration.index == metrics["iteration"]
                )
            )
        assert state == IterationState.UPDATED
        reported.append(metrics)

    storage = tmp_path / "storage"
    summary = drive_point(
        engine, config, storage_root=storage, dispatcher=InlineDispatcher(), report=report
    )
    assert summary["state"] == RunState.DONE
    with session_scope(engine) as session:
        rows = get_run(session, summary["run"]).iterations
        stored = [(it.index, it.gamma, it.chosen_return, dict(it.weights)) for it in rows]
    assert [
        (m["iteration"], m["minsub/gamma"], m["minsub/chosen_return"], m["run"]) for m in reported
    ] == [(index, gamma, chosen, summary["run"]) for index, gamma, chosen, _ in stored]
    pairs = zip(reported, stored, strict=True)
    assert [{k: m[f"minsub/w/{k}"] for k in w} for m, (*_, w) in pairs] == [w for *_, w in stored]
    # A rerun of the sweep finds the done run and reports its iterations again, training nothing.
    first, reported[:] = list(reported), []
    again = InlineDispatcher()
    rerun = drive_point(engine, config, storage_root=storage, dispatcher=again, report=report)
    assert rerun == summary
    assert again.executions == []
    assert reported == first


def test_a_changed_point_gets_a_new_run_and_keeps_the_old_one(db_url: str, tmp_path: Path) -> None:
    engine = make_engine(db_url)
    upgrade(engine)
    storage = tmp_path / "storage"
    old = tiny_config(name="s/p")
    old_id = create_run(engine, old, storage_root=storage)
    assert point_run(engine, old, storage_root=storage) == old_id
    # Trackers change who watches a run, not what it computes: still the point's run.
    watched = old.model_copy(update={"trackers": ["tensorboard"]})
    assert config_changes(get_config(engine, old_id), watched) == []
    assert point_run(engine, watched, storage_root=storage) == old_id
    changed = tiny_config(name="s/p", iterations=4, hyperparams={"n_steps": 64})
    assert [change_text(c) for c in config_changes(get_config(engine, old_id), changed)] == [
        "hyperparams.n_steps: 128 -> 64",
        "iterations: 3 -> 4",
        "hyperparams.batch_size: 64 -> (absent)",
        "hyperparams.n_epochs: 2 -> (absent)",
    ]
    new_id = point_run(engine, changed, storage_root=storage)
    assert new_id != old_id
    assert point_run(engine, changed, storage_root=storage) == new_id  # the newest is followed
    assert get_config(engine, old_id) == old.model_dump(mode="json")  # left as it was


def get_config(engine: Any, run_id: int) -> dict[str, Any]:
    with session_scope(engine) as session:
        return dict(get_run(session, run_id).config)


def test_a_changed_point_stops_the_sweep_unless_forced(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "s.toml"
    path.write_text(SWEEP)
    db = tmp_path / "minsub.db"
    engine = make_engine(f"sqlite:///{db}")
    upgrade(engine)
    _, points = load_sweep(path)
    run_id = create_run(engine, points[0].config, storage_root=tmp_path / "runs")
    path.write_text(SWEEP.replace("iterations = 1", "iterations = 2"))
    args = ["sweep", str(path), "--db", str(db), "--storage", str(tmp_path / "runs")]
    with sqlite3.connect(db) as conn:
        before = conn.execute("SELECT count(*) FROM runs UNION ALL SELECT count(*) FROM jobs")
        counts = before.fetchall()
    refused = CliRunner().invoke(app, args)
    assert refused.exit_code == 2, refused.output
    assert (
        f"point augmentation=false: run {run_id} was created with another config:\n"
        "  iterations: 1 -> 2\n" in refused.stderr
    )
    assert "nothing was run" in refused.stderr and "--force" in refused.stderr
    with sqlite3.connect(db) as conn:
        after = conn.execute("SELECT count(*) FROM runs UNION ALL SELECT count(*) FROM jobs")
        assert after.fetchall() == counts
    # --force lets it through (running it is the slow test's business: here Tune is not started).
    swept: list[list[str]] = []

    def run_sweep(spec: Any, points: Any, **_: Any) -> list[dict[str, Any]]:
        swept.append([p.label for p in points])
        return [{"augmentation": p.values["augmentation"], "state": "done"} for p in points]

    monkeypatch.setattr("orchestrator.sweep.run_sweep", run_sweep)
    forced = CliRunner().invoke(app, [*args, "--force"])
    assert forced.exit_code == 0, forced.output
    assert "--force: 1 point(s) get a new run; their old runs are kept" in forced.stderr
    assert swept == [["augmentation=false", "augmentation=true"]]


def test_trackers_go_to_every_point_and_to_tune(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text(SWEEP.replace("[base]", '[base]\ntrackers = ["mlflow"]'))
    _, points = load_sweep(path, trackers=["tensorboard", "mlflow"])
    assert [p.config.trackers for p in points] == [["mlflow", "tensorboard"]] * 2
    engine = make_engine(f"sqlite:///{tmp_path / 'minsub.db'}")
    upgrade(engine)
    create_run(engine, load_sweep(path)[1][0].config, storage_root=tmp_path / "runs")
    assert changed_points(engine, points) == []  # a tracker more is not another run
    from ray.air.integrations.mlflow import MLflowLoggerCallback
    from ray.tune.logger import TBXLoggerCallback

    spec, _ = load_sweep(path)
    callbacks = tune_callbacks(
        [name for p in points for name in p.config.trackers], sweep=spec, storage=tmp_path
    )
    assert [type(c) for c in callbacks] == [MLflowLoggerCallback, TBXLoggerCallback]
    assert callbacks[0].tracking_uri == f"sqlite:///{tmp_path.resolve()}/mlflow.db"
    assert tune_callbacks([], sweep=spec, storage=tmp_path) == []


def test_a_tracker_whose_package_is_missing_stops_the_sweep_before_the_database(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import importlib.util

    find_spec = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "mlflow" else find_spec(name)
    )
    path = tmp_path / "s.toml"
    path.write_text(SWEEP)
    db = tmp_path / "minsub.db"
    result = CliRunner().invoke(app, ["sweep", str(path), "--db", str(db), "--tracker", "mlflow"])
    assert result.exit_code == 2, result.output
    assert "pip install 'minsub-orch[mlflow]'" in result.stderr
    assert not db.exists()

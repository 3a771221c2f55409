"""Trackers (orchestrator/tracking.py), read back with the trackers' own readers: TensorBoard's
`EventAccumulator` and MLflow's `MlflowClient`, from a real store (the default SQLite store under
the storage folder, or an `mlflow server` on 127.0.0.1 started here).

The fast tests drive scripted runs (no training); the slow ones train, or start an MLflow server,
or kill a real `minsub-orch launch` with -9 and resume it.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import signal
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import Engine, select

from db.engine import make_engine, session_scope
from db.models import Iteration, Job, Run
from db.schema import upgrade
from db.states import TRAINING_KINDS, IterationState, JobState, RunState
from orchestrator import coordinator as coordinator_module
from orchestrator import jobs as jobs_module
from orchestrator.artifacts import run_folder
from orchestrator.config import ExperimentConfig, config_to_toml
from orchestrator.coordinator import Coordinator, create_run
from orchestrator.jobs import Dispatcher
from orchestrator.progress import IterationSummary, NullObserver, summary_of
from orchestrator.tracking import (
    RUN_KEY_TAG,
    MlflowTracker,
    Tracked,
    TrackedRun,
    Tracker,
    TrackerName,
    iteration_metrics,
    open_trackers,
    report_metrics,
    result_metrics,
    tensorboard_folder,
)
from tests.orchestrator.scripted import ScriptedDispatcher
from tests.support import InlineDispatcher, final_state, free_port, tiny_config
from workers.specs import JobSpec, TrainSpec

CONFIG = tiny_config()
"""Three iterations, with held-out reports of two episodes and a result on four."""


def costs(kind: str, iteration: int, slot: int, seeds: tuple[int, ...]) -> list[dict[str, float]]:
    """Novices apart on every feature; candidates better at every iteration."""
    shrink = 0.8 ** (iteration + 1) if kind == "candidate" else 1.0
    base = {"time": 3.0 + slot, "effort": 1.0 + (slot + 1) % 3, "precision": 2.0 - 0.3 * slot}
    return [{k: v * shrink + 0.01 * (seed % 5) for k, v in base.items()} for seed in seeds]


def report_costs(
    kind: str, iteration: int, slot: int, seeds: tuple[int, ...]
) -> list[dict[str, float]]:
    """Held-out episodes: R's (iteration -1) like the novices', a learner's like candidate 0's
    (a resumed run's new dispatcher has not seen the models it evaluates train)."""
    if iteration < 0:
        return costs("pool_init", -1, slot, seeds)
    return costs("candidate", iteration, 0, seeds)


def scripted(engine: Engine) -> ScriptedDispatcher:
    return ScriptedDispatcher(engine, costs, report=report_costs)


class Recorder(NullObserver):
    """Keeps the lines for people."""

    def __init__(self) -> None:
        self.lines: list[str] = []

    def log(self, text: str) -> None:
        self.lines.append(text)


class CrashOnce(Exception):
    """What a kill -9 leaves, in process: the transaction open at the crash is rolled back."""


def new_run(tmp_path: Path, config: ExperimentConfig = CONFIG) -> tuple[Engine, int, Path]:
    engine = make_engine(f"sqlite:///{tmp_path / 'minsub.db'}")
    upgrade(engine)
    storage = tmp_path / "storage"
    return engine, create_run(engine, config, storage_root=storage), storage


def drive(
    engine: Engine,
    run_id: int,
    storage: Path,
    names: Sequence[TrackerName],
    *,
    observer: NullObserver | None = None,
    before: Sequence[Tracker] = (),
    dispatcher: Dispatcher | None = None,
    tensorboard: bool = False,
) -> RunState:
    """Drive the run with the trackers `before`, then `names`, on `dispatcher` (default:
    scripted episodes)."""
    run = TrackedRun.of(engine, run_id, storage)
    trackers = [*before, *open_trackers(names, run)]
    with Tracked(observer or NullObserver(), trackers) as tracked:
        return Coordinator(
            engine,
            run_id,
            storage_root=storage,
            dispatcher=dispatcher or scripted(engine),
            observer=tracked,
            tensorboard=tensorboard,
            poll_interval=0,
        ).drive()


def crash_at(monkeypatch: pytest.MonkeyPatch, name: str, n: int) -> None:
    """Raise `CrashOnce` at the n-th pass of failpoint `name`: a kill in process (the open
    transaction rolls back, the trackers keep what they logged)."""
    hits: list[str] = []

    def crash(point: str) -> None:
        if point == name:
            hits.append(point)
            if len(hits) == n:
                raise CrashOnce(point)

    monkeypatch.setattr(coordinator_module, "failpoint", crash)


def updated_iterations(engine: Engine, run_id: int) -> dict[int, IterationSummary]:
    """The run's updated iterations as stored, by index."""
    with session_scope(engine) as s:
        its = s.scalars(
            select(Iteration).where(
                Iteration.run_id == run_id, Iteration.state == IterationState.UPDATED
            )
        )
        return {it.index: summary_of(it, iterations=CONFIG.iterations) for it in its}


def expected_metrics(engine: Engine, run_id: int) -> dict[tuple[str, int], float]:
    """Every (metric, step) a tracker of the finished run holds, from the database."""
    expected: dict[tuple[str, int], float] = {}
    for index, summary in updated_iterations(engine, run_id).items():
        for name, value in (iteration_metrics(summary) | report_metrics(summary)).items():
            expected[name, index] = value
    with session_scope(engine) as s:
        run = s.get(Run, run_id)
        assert run is not None and run.result is not None
        result = run.result
    for name, value in result_metrics(result).items():
        expected[name, result["iteration"]] = value
    return expected


def tensorboard_events(folder: Path) -> dict[str, list[tuple[int, float]]]:
    """Every scalar event in `folder`, by tag: (step, value), duplicates kept."""
    from tensorboard.backend.event_processing.event_accumulator import SCALARS, EventAccumulator

    events = EventAccumulator(str(folder), size_guidance={SCALARS: 0})
    events.Reload()
    return {tag: [(e.step, e.value) for e in events.Scalars(tag)] for tag in events.Tags()[SCALARS]}


def assert_each_once(events: Mapping[str, list[tuple[int, float]]], expected: Mapping) -> None:
    """Every expected (metric, step) logged exactly once, with its value, and nothing else."""
    seen = [(tag, step) for tag, points in events.items() for step, _ in points]
    assert sorted(seen) == sorted(expected), set(seen) ^ set(expected)
    for tag, points in events.items():
        for step, value in points:
            assert value == pytest.approx(expected[tag, step], rel=1e-6), (tag, step)


# TensorBoard ------------------------------------------------------------------------------------


def test_tensorboard_holds_each_iterations_minsub_scalars_once(tmp_path: Path) -> None:
    pytest.importorskip("tensorboard")
    engine, run_id, storage = new_run(tmp_path)
    assert drive(engine, run_id, storage, ["tensorboard"]) == RunState.DONE
    expected = expected_metrics(engine, run_id)
    its = updated_iterations(engine, run_id)
    assert sorted(its) == [0, 1, 2]
    names = {name for name, _ in expected}
    features = ("time", "effort", "precision")
    for what in ("w", "alpha", "support_vectors", "gamma_k"):
        assert {f"minsub/{what}/{f}" for f in features} <= names
    assert {"minsub/J", "minsub/gamma", "minsub/return_mean", "minsub/return_iqm"} <= names
    assert {("report/gamma", t) for t in (0, 1, 2)} <= set(expected)  # every report was written
    folder = tensorboard_folder(run_folder(storage, run_id)) / "minsub"
    assert_each_once(tensorboard_events(folder), expected)
    assert expected["minsub/gamma", 1] == its[1].gamma
    assert expected["minsub/support_vectors/time", 0] == its[0].support_counts["time"]
    assert expected["report/gamma", 2] == its[2].report_gamma


def test_a_relative_storage_reaches_the_workers_as_absolute_folders(tmp_path: Path) -> None:
    """A Ray worker runs in its node's working directory (`ray start`'s), not the coordinator's:
    SB3's TensorBoard logs and the checkpoints must go to the run's storage all the same."""
    config = tiny_config(iterations=1, checkpoint_every=128)
    engine = make_engine(f"sqlite:///{tmp_path / 'minsub.db'}")
    upgrade(engine)
    storage = Path("storage")  # the tests run in tmp_path
    run_id = create_run(engine, config, storage_root=storage)
    dispatcher = scripted(engine)
    assert drive(engine, run_id, storage, [], dispatcher=dispatcher, tensorboard=True) == "done"
    trainings = [s.spec.train for s in dispatcher.submissions if s.spec.train is not None]
    assert trainings
    for train in trainings:
        for folder in (train.tensorboard_dir, train.checkpoint_dir):
            assert folder is not None and Path(folder).is_absolute(), folder
            assert Path(folder).is_relative_to(tmp_path / "storage"), folder


@pytest.mark.parametrize(
    ("checkpoint_every", "tensorboard"), [(0, False), (0, True), (128, False), (128, True)]
)
def test_an_attempt_gets_only_the_folders_it_uses(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, checkpoint_every: int, tensorboard: bool
) -> None:
    """A training's attempt names a checkpoint folder only when it checkpoints and a TensorBoard
    folder only with the tracker; without either it is the spec as stored, not rebuilt."""
    rebuilt: list[object] = []
    replace = dataclasses.replace

    def counting(obj: Any, /, **changes: Any) -> Any:
        if isinstance(obj, JobSpec | TrainSpec):
            rebuilt.append(obj)
        return replace(obj, **changes)

    monkeypatch.setattr(jobs_module.dataclasses, "replace", counting)
    config = tiny_config(iterations=1, checkpoint_every=checkpoint_every)
    engine = make_engine(f"sqlite:///{tmp_path / 'minsub.db'}")
    upgrade(engine)
    run_id = create_run(engine, config, storage_root=tmp_path)
    dispatcher = scripted(engine)
    assert (
        drive(engine, run_id, tmp_path, [], dispatcher=dispatcher, tensorboard=tensorboard)
        == "done"
    )
    trainings = [s.spec.train for s in dispatcher.submissions if s.spec.train is not None]
    assert trainings
    for train in trainings:
        assert (train.checkpoint_dir is not None) == (checkpoint_every > 0)
        assert (train.tensorboard_dir is not None) == tensorboard
    # Two rebuilds (the TrainSpec, then the JobSpec around it) per training, or none at all.
    assert len(rebuilt) == (2 * len(trainings) if checkpoint_every or tensorboard else 0)


def test_a_run_resumed_after_a_crash_continues_its_trackers_without_a_duplicated_step(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The crash comes after the trackers logged iteration 1 and before its update committed:
    the resumed coordinator recomputes it (equal) and the trackers log it no second time."""
    pytest.importorskip("tensorboard")
    engine, run_id, storage = new_run(tmp_path)
    crash_at(monkeypatch, "iteration_reported", 2)
    with pytest.raises(CrashOnce):
        drive(engine, run_id, storage, ["tensorboard"])
    with session_scope(engine) as s:
        states = {it.index: it.state for it in s.scalars(select(Iteration))}
    assert states == {0: IterationState.UPDATED, 1: IterationState.TRAINING}
    folder = tensorboard_folder(run_folder(storage, run_id)) / "minsub"
    assert {s for s, _ in tensorboard_events(folder)["minsub/gamma"]} == {0, 1}

    assert drive(engine, run_id, storage, ["tensorboard"]) == RunState.DONE
    assert_each_once(tensorboard_events(folder), expected_metrics(engine, run_id))


def test_a_tracker_added_on_resume_logs_the_iterations_done_before(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("tensorboard")
    engine, run_id, storage = new_run(tmp_path)
    crash_at(monkeypatch, "iteration_reported", 3)
    with pytest.raises(CrashOnce):
        drive(engine, run_id, storage, [])
    assert sorted(updated_iterations(engine, run_id)) == [0, 1]
    folder = tensorboard_folder(run_folder(storage, run_id)) / "minsub"
    assert not folder.exists()
    assert drive(engine, run_id, storage, ["tensorboard"]) == RunState.DONE
    assert_each_once(tensorboard_events(folder), expected_metrics(engine, run_id))


class Broken(NullObserver):
    """A tracker whose store is gone: every call raises."""

    name: TrackerName = "mlflow"
    where = "nowhere"

    def __init__(self) -> None:
        self.calls = 0

    def iteration(self, summary: IterationSummary) -> None:
        self.calls += 1
        raise ConnectionError("the tracking server is down")

    def close(self) -> None:
        pass


def test_a_failing_tracker_warns_once_and_the_run_goes_on_unchanged(tmp_path: Path) -> None:
    pytest.importorskip("tensorboard")
    engine, run_id, storage = new_run(tmp_path)
    broken, recorder = Broken(), Recorder()
    state = drive(engine, run_id, storage, ["tensorboard"], observer=recorder, before=[broken])
    assert state == RunState.DONE
    warnings = [line for line in recorder.lines if line.startswith("warning:")]
    assert warnings == [
        "warning: tracker mlflow failed (ConnectionError: the tracking server is down); the run "
        "goes on without it (a resume catches it up)"
    ]
    assert broken.calls == 1  # dropped at its first failure: no wait on a dead server per call
    # The other tracker went on, and the run decided what a run without trackers decides.
    folder = tensorboard_folder(run_folder(storage, run_id)) / "minsub"
    assert_each_once(tensorboard_events(folder), expected_metrics(engine, run_id))
    plain, plain_id, plain_storage = new_run(tmp_path / "plain")
    assert drive(plain, plain_id, plain_storage, []) == RunState.DONE
    assert final_state(str(engine.url), run_id) == final_state(str(plain.url), plain_id)


def test_tensorboard_dir_is_not_part_of_any_job_key(tmp_path: Path) -> None:
    from workers.specs import JobSpec

    engine, run_id, _ = new_run(tmp_path)
    with session_scope(engine) as s:
        jobs = s.scalars(select(Job).where(Job.run_id == run_id)).all()
        assert jobs
        for job in jobs:
            logged = JobSpec.from_json(job.spec, tensorboard_dir=str(tmp_path / "tb"))
            plain = JobSpec.from_json(job.spec)
            assert logged.train is not None and logged.train.tensorboard_dir
            assert logged.key(None) == plain.key(None) == job.training_key
            assert plain.train is not None
            assert logged.train.identity() == plain.train.identity()


@pytest.mark.slow
def test_trained_jobs_log_sb3_under_the_run_and_a_run_without_trackers_reuses_them(
    tmp_path: Path,
) -> None:
    """Real trainings: each job's SB3 logs in `tb/job-<id>`; then the same config without
    trackers, in the same database, reuses every training and decides the same."""
    pytest.importorskip("tensorboard")
    config = tiny_config(iterations=1, trackers=["tensorboard"])
    engine, run_id, storage = new_run(tmp_path, config)
    state = drive(
        engine, run_id, storage, config.trackers, dispatcher=InlineDispatcher(), tensorboard=True
    )
    assert state == RunState.DONE
    tb = tensorboard_folder(run_folder(storage, run_id))
    with session_scope(engine) as s:
        trained = s.scalars(
            select(Job).where(Job.run_id == run_id, Job.kind.in_(TRAINING_KINDS))
        ).all()
        assert all(j.state == JobState.DONE for j in trained) and len(trained) == 5
        trained_ids = {j.id for j in trained}
    assert {p.name for p in tb.iterdir()} == {"minsub"} | {f"job-{i}" for i in trained_ids}
    for job_id in trained_ids:
        (logs,) = (tb / f"job-{job_id}").iterdir()  # SB3's `ppo-seed<seed>_1`: one attempt
        assert "time/fps" in tensorboard_events(logs)

    plain_config = config.model_copy(update={"trackers": []})
    plain_id = create_run(engine, plain_config, storage_root=storage)
    assert drive(engine, plain_id, storage, [], dispatcher=InlineDispatcher()) == RunState.DONE
    with session_scope(engine) as s:
        again = s.scalars(select(Job).where(Job.run_id == plain_id)).all()
        assert all(j.reused_job_id is not None for j in again), [j.id for j in again]
    assert final_state(str(engine.url), plain_id) == final_state(str(engine.url), run_id)


# MLflow -----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def mlflow_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """`mlflow server` on 127.0.0.1, its own SQLite store and artifact folder, for this module."""
    pytest.importorskip("mlflow")
    folder = tmp_path_factory.mktemp("mlflow-server")
    port = free_port()
    mlflow = shutil.which("mlflow")
    assert mlflow, "the mlflow extra installs the mlflow command"
    server = subprocess.Popen(
        [
            mlflow,
            "server",
            "--host=127.0.0.1",
            f"--port={port}",
            "--workers=1",
            f"--backend-store-uri=sqlite:///{folder / 'mlflow.db'}",
            f"--artifacts-destination={(folder / 'artifacts').as_uri()}",
        ],
        cwd=folder,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        # No background job runner: nothing here needs one, and it is a process per worker.
        env=os.environ | {"MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"},
        start_new_session=True,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 240  # two busy cores: it has taken a minute
        while True:
            try:
                with urllib.request.urlopen(f"{url}/health", timeout=2):
                    break
            except OSError:
                assert server.poll() is None, "mlflow server exited"
                assert time.monotonic() < deadline, "mlflow server never answered"
                time.sleep(1)
        yield url
    finally:
        os.killpg(server.pid, signal.SIGKILL)
        server.wait(timeout=30)


def mlflow_runs(uri: str, run: TrackedRun) -> list[Any]:
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    experiments = [e.experiment_id for e in client.search_experiments()]
    return list(
        client.search_runs(experiments, filter_string=f"tags.`{RUN_KEY_TAG}` = '{run.key}'")
    )


def mlflow_events(uri: str, mlflow_run_id: str) -> dict[str, list[tuple[int, float]]]:
    """Every metric of the MLflow run, by key: (step, value), duplicates kept."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    return {
        key: [(m.step, m.value) for m in client.get_metric_history(mlflow_run_id, key)]
        for key in client.get_run(mlflow_run_id).data.metrics
    }


@pytest.mark.slow
def test_mlflow_default_store_is_under_the_storage_folder_and_resume_continues_the_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("mlflow")
    from mlflow.tracking import MlflowClient

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    engine, run_id, storage = new_run(tmp_path)
    crash_at(monkeypatch, "iteration_reported", 2)
    with pytest.raises(CrashOnce):
        drive(engine, run_id, storage, ["mlflow"])
    uri = f"sqlite:///{storage.resolve()}/mlflow.db"
    run = TrackedRun.of(engine, run_id, storage)
    (first,) = mlflow_runs(uri, run)
    assert first.info.status == "KILLED"  # the drive ended by an exception
    assert {s for s, _ in mlflow_events(uri, first.info.run_id)["minsub/gamma"]} == {0, 1}

    assert drive(engine, run_id, storage, ["mlflow"]) == RunState.DONE
    (again,) = mlflow_runs(uri, run)
    assert again.info.run_id == first.info.run_id and again.info.status == "FINISHED"
    assert_each_once(mlflow_events(uri, again.info.run_id), expected_metrics(engine, run_id))
    params = again.data.params
    assert params["candidates"] == "2" and params["minsub.lam"] == "0.01"
    assert params["env_id"] == "minsub/CursorPointing-v0" and params["features"] == "null"
    assert params["pool.novices"].startswith('[{"name": "default"')
    assert again.data.tags["minsub_orch.run_id"] == str(run_id)
    experiment = MlflowClient(tracking_uri=uri).get_experiment(again.info.experiment_id)
    assert experiment.artifact_location == (storage.resolve() / "mlartifacts").as_uri()


@pytest.mark.slow
def test_mlflow_server_run_has_the_metrics_and_the_artifacts(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, mlflow_server: str
) -> None:
    from mlflow.tracking import MlflowClient

    monkeypatch.setenv("MLFLOW_TRACKING_URI", mlflow_server)
    engine, run_id, storage = new_run(tmp_path)
    picture = tmp_path / "plot.png"
    picture.write_bytes(b"\x89PNG not really")
    run = TrackedRun.of(engine, run_id, storage)
    tracker = MlflowTracker(run, artifacts=lambda: [picture])
    assert drive(engine, run_id, storage, [], before=[tracker]) == RunState.DONE
    (found,) = mlflow_runs(mlflow_server, run)
    assert found.info.run_id == tracker.mlflow_run_id and found.info.status == "FINISHED"
    assert_each_once(
        mlflow_events(mlflow_server, found.info.run_id), expected_metrics(engine, run_id)
    )
    client = MlflowClient(tracking_uri=mlflow_server)
    assert [a.path for a in client.list_artifacts(found.info.run_id)] == ["plot.png"]
    assert not (storage / "mlflow.db").exists()  # the server's store, not the default one


@pytest.mark.slow
def test_an_unreachable_mlflow_server_warns_once_and_the_run_goes_on(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("mlflow")
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"http://127.0.0.1:{free_port()}")
    engine, run_id, storage = new_run(tmp_path)
    recorder = Recorder()
    started = time.monotonic()
    assert drive(engine, run_id, storage, ["mlflow"], observer=recorder) == RunState.DONE
    assert time.monotonic() - started < 60  # no minutes of retries
    warnings = [line for line in recorder.lines if line.startswith("warning:")]
    assert len(warnings) == 1 and "tracker mlflow failed" in warnings[0], recorder.lines
    plain, plain_id, plain_storage = new_run(tmp_path / "plain")
    assert drive(plain, plain_id, plain_storage, []) == RunState.DONE
    assert final_state(str(engine.url), run_id) == final_state(str(plain.url), plain_id)


# The command line, killed with -9 and resumed -----------------------------------------------------


@pytest.mark.slow
def test_launch_killed_with_sigkill_then_resume_continues_both_trackers(
    tmp_path: Path, ray_cluster: str, mlflow_server: str
) -> None:
    """`launch --tracker tensorboard --tracker mlflow` killed -9 after the trackers logged
    iteration 0 and before its update committed; `resume` finishes: one MLflow run and one
    TensorBoard folder, each (metric, step) once, the plot and the best model's GIF stored."""
    from mlflow.tracking import MlflowClient

    config = tmp_path / "tiny.toml"
    config.write_text(config_to_toml(tiny_config(iterations=2), preset="smoke"))
    url = f"sqlite:///{tmp_path / 'minsub.db'}"
    storage = tmp_path / "runs"
    common = ["--address", ray_cluster, "--db", url, "--storage", str(storage)]
    env = os.environ | {"MLFLOW_TRACKING_URI": mlflow_server}
    trackers = ["--tracker", "tensorboard", "--tracker", "mlflow"]

    def minsub(*args: str, **extra: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "cli", *args],
            capture_output=True,
            text=True,
            env=env | extra,
            timeout=600,
        )

    killed = minsub(
        "launch", "--config", str(config), *trackers, *common,
        MINSUB_FAILPOINT="iteration_reported:1",
    )  # fmt: skip
    assert killed.returncode == -signal.SIGKILL, killed.stdout + killed.stderr
    engine = make_engine(url)
    run = TrackedRun.of(engine, 1, storage)
    assert run.config["trackers"] == ["tensorboard", "mlflow"]
    (first,) = mlflow_runs(mlflow_server, run)
    assert first.info.status == "RUNNING"  # nobody ended it
    assert [s for s, _ in mlflow_events(mlflow_server, first.info.run_id)["minsub/gamma"]] == [0]

    resumed = minsub("resume", "1", *common)
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert "tracking to mlflow: run" in resumed.stdout
    (again,) = mlflow_runs(mlflow_server, run)
    assert again.info.run_id == first.info.run_id and again.info.status == "FINISHED"
    expected = expected_metrics(engine, 1)
    assert {step for _, step in expected if _ == "minsub/gamma"} == {0, 1}
    assert_each_once(mlflow_events(mlflow_server, again.info.run_id), expected)
    folder = tensorboard_folder(run_folder(storage, 1))
    assert_each_once(tensorboard_events(folder / "minsub"), expected)
    artifacts = MlflowClient(tracking_uri=mlflow_server).list_artifacts(again.info.run_id)
    assert sorted(a.path for a in artifacts) == ["best.gif", "plot.png"]
    assert (run_folder(storage, 1) / "best.gif").read_bytes()[:6] in (b"GIF87a", b"GIF89a")
    with session_scope(engine) as s:
        trained = s.scalars(select(Job.id).where(Job.kind.in_(TRAINING_KINDS))).all()
    assert {f"job-{i}" for i in trained} <= {p.name for p in folder.iterdir()}

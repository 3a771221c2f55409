"""Trackers: a run's iterations logged to TensorBoard or MLflow, beside the database.

A tracker is an `Observer` (`orchestrator.progress`): the coordinator tells it what it tells the
CLI, and reads nothing back, so no tracker changes a decision or a job's key. The CLI (or a
sweep's trial) wraps its own observer and the run's trackers in `Tracked`, which hands every
call to each; a tracker that raises (its server down, a full disk) is dropped with one warning
and the run goes on without it.

Both trackers log the same metrics (`iteration_metrics`, `report_metrics`, `result_metrics`) at
step = the iteration's index, and log a (metric, step) at most once: when the drive starts they
read what their store already holds, then log whatever of the run's `past` iterations
(`Observer.started`, as stored in the database) is missing. So a resume, after a kill -9 too,
continues the same TensorBoard folder and the same MLflow run without a duplicated step, and a
tracker that failed, or was added on `resume`, catches up.

mlflow and tensorboard are optional extras, imported only when a tracker starts: the config and
the CLI import this module.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from db.states import RunState
from orchestrator.progress import IterationSummary, NullObserver, Observer
from orchestrator.tracker_names import TRACKER_NAMES, TrackerName

if TYPE_CHECKING:
    from sqlalchemy import Engine


def tensorboard_folder(run_folder: Path) -> Path:
    """Where a run's TensorBoard logs go: `minsub/` (the MinSub scalars) and `job-<id>/` (SB3's,
    one folder per training job) under `<storage>/run-<id>/tb`."""
    return run_folder / "tb"


def check_trackers(names: Iterable[str]) -> None:
    """`ConfigError` naming the extra to install when a tracker's package is missing (checked
    without importing it)."""
    from orchestrator.config import ConfigError

    for name in names:
        if importlib.util.find_spec(name) is None:
            raise ConfigError(
                f"tracker {name}: the {name} package is not installed; "
                f"pip install 'minsub-orch[{name}]'"
            )


# What is logged -----------------------------------------------------------------------------


def iteration_metrics(summary: IterationSummary) -> dict[str, float]:
    """An updated iteration's MinSub scalars, on its selection episodes: J, gamma, the returns
    (the candidates' mean and IQM, the chosen learner's), and per feature k w_k, alpha_k,
    |SV_k| and gamma_k."""
    metrics = {
        "minsub/J": summary.subdominance,
        "minsub/gamma": summary.gamma,
        "minsub/return_mean": summary.return_mean,
        "minsub/return_iqm": summary.return_iqm,
        "minsub/chosen_return": summary.chosen_return,
    }
    per_feature: dict[str, Mapping[str, float]] = {
        "w": summary.weights,
        "alpha": summary.alphas,
        "support_vectors": summary.support_counts,
        "gamma_k": summary.gamma_per_feature,
    }
    for what, values in per_feature.items():
        metrics |= {f"minsub/{what}/{feature}": value for feature, value in values.items()}
    return {name: float(value) for name, value in metrics.items()}


def report_metrics(summary: IterationSummary) -> dict[str, float]:
    """An iteration's held-out report (ALGORITHM.md section 7.1), once written; else nothing."""
    if summary.report_gamma is None or summary.report_return_mean is None:
        return {}
    metrics = {
        "report/gamma": summary.report_gamma,
        "report/return_mean": summary.report_return_mean,
    }
    for feature, value in (summary.report_gamma_per_feature or {}).items():
        metrics[f"report/gamma_k/{feature}"] = value
    return {name: float(value) for name, value in metrics.items()}


RESULT_FIGURES = (
    "report_gamma",
    "report_gamma_exact",
    "report_gamma_strict",
    "report_return_mean",
    "report_fall_rate",
    "report_episodes",
)
"""The scalars of `runs.result` a tracker logs (`result/<name>`, at the result's iteration)."""


def result_metrics(result: Mapping[str, Any]) -> dict[str, float]:
    """The run's result on its final held-out report episodes, and which kind of model it is:
    `result/from_final_retrain` is 1 for a learner of the final retraining, 0 for the
    best-so-far learner (ALGORITHM.md 7.2; results stored before it have no kind: 0)."""
    metrics = {f"result/{name}": float(result[name]) for name in RESULT_FIGURES}
    metrics["result/from_final_retrain"] = float(result.get("kind") == "final_retrain")
    return metrics


# The trackers -------------------------------------------------------------------------------


class Tracker(Observer, Protocol):
    """An `Observer` that logs somewhere else than the screen; `Tracked` closes it at the end."""

    name: TrackerName

    @property
    def where(self) -> str:
        """Where it logs, for people (said once it has started)."""

    def close(self) -> None:
        """The drive is over (done, failed, interrupted or crashed): flush and let go."""


class StepTracker(NullObserver, ABC):
    """Logs every (metric, step) once: what the store already holds is read by `_open` when the
    drive starts, then the run's past iterations fill in what is missing."""

    def __init__(self) -> None:
        self._logged: set[tuple[str, int]] = set()

    def started(self, past: Sequence[IterationSummary]) -> None:
        self._logged = self._open()
        for summary in past:
            self.iteration(summary)
            self.reported(summary)

    def iteration(self, summary: IterationSummary) -> None:
        self._log_new(iteration_metrics(summary), summary.index)

    def reported(self, summary: IterationSummary) -> None:
        self._log_new(report_metrics(summary), summary.index)

    def finished(self, state: RunState, result: Mapping[str, Any] | None) -> None:
        if result is not None:
            self._log_new(result_metrics(result), int(result["iteration"]))

    def _log_new(self, metrics: Mapping[str, float], step: int) -> None:
        new = {name: value for name, value in metrics.items() if (name, step) not in self._logged}
        if new:
            self._write(new, step)
            self._logged.update((name, step) for name in new)

    @abstractmethod
    def _open(self) -> set[tuple[str, int]]:
        """Connect; the (metric, step) pairs logged before."""

    @abstractmethod
    def _write(self, metrics: Mapping[str, float], step: int) -> None:
        """Log `metrics` at `step`, durably (a kill -9 after it loses none of them)."""


class TensorBoardTracker(StepTracker):
    """The MinSub scalars in `folder` (`<storage>/run-<id>/tb/minsub`), read back on resume with
    TensorBoard's own `EventAccumulator`. SB3's own logs of each training are not written here
    but by the workers (`Coordinator(tensorboard=True)`)."""

    name: TrackerName = "tensorboard"

    def __init__(self, folder: Path) -> None:
        super().__init__()
        self.folder = folder
        self._writer: Any = None

    @property
    def where(self) -> str:
        return f"tensorboard --logdir {self.folder.parent}"

    def _open(self) -> set[tuple[str, int]]:
        return logged_scalars(self.folder)

    def _write(self, metrics: Mapping[str, float], step: int) -> None:
        if self._writer is None:  # a new event file only when there is something to add
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(log_dir=str(self.folder))
        for tag, value in metrics.items():
            self._writer.add_scalar(tag, value, step)
        self._writer.flush()

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()


def logged_scalars(folder: Path) -> set[tuple[str, int]]:
    """The (tag, step) pairs of the scalars in `folder`'s event files."""
    if not folder.is_dir():
        return set()
    from tensorboard.backend.event_processing.event_accumulator import (
        SCALARS,
        EventAccumulator,
    )

    events = EventAccumulator(str(folder), size_guidance={SCALARS: 0})  # 0: keep every event
    events.Reload()
    return {(tag, e.step) for tag in events.Tags()[SCALARS] for e in events.Scalars(tag)}


@dataclass(frozen=True)
class TrackedRun:
    """Which run a tracker follows, and where its files are."""

    run_id: int
    name: str | None
    database: str
    """the database's URL, password hidden"""
    created_at: str
    config: Mapping[str, Any]
    """the run's stored config (`runs.config`)"""
    storage_root: Path

    @classmethod
    def of(cls, engine: Engine, run_id: int, storage_root: Path) -> TrackedRun:
        from db.engine import session_scope
        from db.repository import get_run

        with session_scope(engine) as session:
            run = get_run(session, run_id)
            return cls(
                run_id=run.id,
                name=run.name,
                database=engine.url.render_as_string(hide_password=True),
                created_at=run.created_at.isoformat(),
                config=dict(run.config),
                storage_root=storage_root,
            )

    @property
    def folder(self) -> Path:
        from orchestrator.artifacts import run_folder

        return run_folder(self.storage_root, self.run_id)

    def trackers(self, extra: Iterable[str] = ()) -> list[str]:
        """The trackers the run is logged to: its config's, then `extra` (a command line's, a
        sweep point's), each once."""
        return list(dict.fromkeys([*self.config.get("trackers", []), *extra]))

    @property
    def key(self) -> str:
        """One run of one database, wherever it is tracked (a database deleted and made again
        reuses run ids; its runs have other creation times)."""
        what = json.dumps([self.database, self.run_id, self.created_at])
        return hashlib.sha256(what.encode()).hexdigest()[:32]


MLFLOW_EXPERIMENT = "minsub-orch"
"""The MLflow experiment of every run, unless `MLFLOW_EXPERIMENT_NAME` names another."""
RUN_KEY_TAG = "minsub_orch.run_key"
_FAIL_FAST = {
    "MLFLOW_HTTP_REQUEST_MAX_RETRIES": "2",
    "MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR": "1",
    "MLFLOW_HTTP_REQUEST_TIMEOUT": "10",
}
"""MLflow's defaults retry a dead server for minutes, with the coordinator waiting: a tracker
gives up within seconds instead, unless these variables say otherwise."""
_PARAM_LENGTH = 6000  # the longest parameter value every MLflow store accepts


def mlflow_uri(storage_root: Path) -> str:
    """`MLFLOW_TRACKING_URI`, else a local store under the storage folder: `mlflow.db`, a
    SQLite database (MLflow 3 refuses its plain-file store unless told otherwise)."""
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{storage_root.resolve()}/mlflow.db"


class MlflowTracker(StepTracker):
    """One MLflow run per minsub-orch run (found again by its `minsub_orch.run_key` tag): the
    config as params, the metrics at step = iteration, and once the run is done what
    `artifacts` returns (the CLI's plot and GIF of the best model)."""

    name: TrackerName = "mlflow"

    def __init__(
        self, run: TrackedRun, *, artifacts: Callable[[], Sequence[Path]] | None = None
    ) -> None:
        super().__init__()
        self.run = run
        self.artifacts = artifacts
        self.uri = mlflow_uri(run.storage_root)
        self._client: Any = None
        self.mlflow_run_id: str | None = None
        self._ended = False

    @property
    def where(self) -> str:
        return f"run {self.mlflow_run_id} at {self.uri}"

    def _open(self) -> set[tuple[str, int]]:
        for variable, value in _FAIL_FAST.items():
            os.environ.setdefault(variable, value)
        from mlflow.tracking import MlflowClient

        client = MlflowClient(tracking_uri=self.uri)
        experiment = self._experiment(client)
        found = client.search_runs(
            [experiment], filter_string=f"tags.`{RUN_KEY_TAG}` = '{self.run.key}'", max_results=1
        )
        if found:
            self.mlflow_run_id = found[0].info.run_id
            client.update_run(self.mlflow_run_id, status="RUNNING")
        else:
            self.mlflow_run_id = self._create(client, experiment)
        self._client = client
        return {
            (name, metric.step)
            for name in client.get_run(self.mlflow_run_id).data.metrics
            for metric in client.get_metric_history(self.mlflow_run_id, name)
        }

    def _experiment(self, client: Any) -> str:
        name = os.environ.get("MLFLOW_EXPERIMENT_NAME") or MLFLOW_EXPERIMENT
        experiment = client.get_experiment_by_name(name)
        if experiment is not None:
            return str(experiment.experiment_id)
        # A local store keeps its artifacts beside it (MLflow's default is the working folder);
        # a server decides for itself.
        local = not os.environ.get("MLFLOW_TRACKING_URI")
        location = (self.run.storage_root.resolve() / "mlartifacts").as_uri() if local else None
        return str(client.create_experiment(name, artifact_location=location))

    def _create(self, client: Any, experiment: str) -> str:
        from mlflow.entities import Param

        run = self.run
        created = client.create_run(
            experiment,
            run_name=f"run-{run.run_id}" + (f" {run.name}" if run.name else ""),
            tags={
                RUN_KEY_TAG: run.key,
                "minsub_orch.run_id": str(run.run_id),
                "minsub_orch.database": run.database,
                "minsub_orch.env_id": str(run.config.get("env_id")),
            },
        )
        run_id = str(created.info.run_id)
        params = [Param(k, v[:_PARAM_LENGTH]) for k, v in flat_params(run.config).items()]
        for first in range(0, len(params), 100):  # at most 100 params per request
            client.log_batch(run_id, params=params[first : first + 100])
        return run_id

    def _write(self, metrics: Mapping[str, float], step: int) -> None:
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        batch = [Metric(name, value, now, step) for name, value in metrics.items()]
        self._client.log_batch(self.mlflow_run_id, metrics=batch)

    def finished(self, state: RunState, result: Mapping[str, Any] | None) -> None:
        super().finished(state, result)
        if state == RunState.DONE and self.artifacts is not None:
            for path in self.artifacts():
                self._client.log_artifact(self.mlflow_run_id, str(path))
        status = "FINISHED" if state == RunState.DONE else "FAILED"
        self._client.set_terminated(self.mlflow_run_id, status=status)
        self._ended = True

    def close(self) -> None:
        if self._client is not None and not self._ended:  # Ctrl-C, SIGTERM, a crash
            self._client.set_terminated(self.mlflow_run_id, status="KILLED")


def flat_params(config: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """A config as MLflow params: tables by dotted keys (`minsub.lam`), strings as they are,
    anything else (numbers, lists, null) as JSON text."""
    flat: dict[str, str] = {}
    for key, value in config.items():
        if isinstance(value, Mapping) and value:
            flat |= flat_params(value, f"{prefix}{key}.")
        else:
            text = value if isinstance(value, str) else json.dumps(value, sort_keys=True)
            flat[f"{prefix}{key}"] = text
    return flat


# Fanning out ------------------------------------------------------------------------------


class Tracked:
    """`observer` and `trackers` as one `Observer`: each call goes to `observer`, then to every
    tracker still working. A tracker that raises is dropped for the rest of the drive, with one
    warning through `observer.log`. A context manager: on exit the trackers are closed."""

    def __init__(self, observer: Observer, trackers: Sequence[Tracker]) -> None:
        self.observer = observer
        self.trackers = list(trackers)

    def __enter__(self) -> Tracked:
        return self

    def __exit__(self, *exc: object) -> None:
        self._each(lambda t: t.close())

    def started(self, past: Sequence[IterationSummary]) -> None:
        self.observer.started(past)
        self._each(lambda t: t.started(past))
        for tracker in self.trackers:
            self.observer.log(f"tracking to {tracker.name}: {tracker.where}")

    def stage(self, text: str, *, jobs: int) -> None:
        self.observer.stage(text, jobs=jobs)
        self._each(lambda t: t.stage(text, jobs=jobs))

    def job_progress(self, key: int, label: str, done: int, total: int) -> None:
        self.observer.job_progress(key, label, done, total)
        self._each(lambda t: t.job_progress(key, label, done, total))

    def job_finished(self, key: int, label: str, *, ok: bool, message: str = "") -> None:
        self.observer.job_finished(key, label, ok=ok, message=message)
        self._each(lambda t: t.job_finished(key, label, ok=ok, message=message))

    def iteration(self, summary: IterationSummary) -> None:
        self.observer.iteration(summary)
        self._each(lambda t: t.iteration(summary))

    def reported(self, summary: IterationSummary) -> None:
        self.observer.reported(summary)
        self._each(lambda t: t.reported(summary))

    def finished(self, state: RunState, result: Mapping[str, Any] | None) -> None:
        self.observer.finished(state, result)
        self._each(lambda t: t.finished(state, result))

    def log(self, text: str) -> None:
        self.observer.log(text)
        self._each(lambda t: t.log(text))

    def _each(self, call: Callable[[Tracker], None]) -> None:
        for tracker in list(self.trackers):
            try:
                call(tracker)
            except Exception as err:  # a tracker never stops the run
                self.trackers.remove(tracker)
                message = (
                    f"tracker {tracker.name} failed ({type(err).__name__}: {err}); the run goes "
                    "on without it (a resume catches it up)"
                )
                self.observer.log(f"warning: {message}")


def open_trackers(
    names: Iterable[str],
    run: TrackedRun,
    *,
    artifacts: Callable[[], Sequence[Path]] | None = None,
) -> list[Tracker]:
    """The trackers `names` (each once, in order) of `run`; nothing is opened before the drive
    starts (`Observer.started`)."""
    made: list[Tracker] = []
    for name in dict.fromkeys(names):
        if name == "tensorboard":
            made.append(TensorBoardTracker(tensorboard_folder(run.folder) / "minsub"))
        elif name == "mlflow":
            made.append(MlflowTracker(run, artifacts=artifacts))
        else:
            raise ValueError(f"unknown tracker {name!r}; trackers: {', '.join(TRACKER_NAMES)}")
    return made

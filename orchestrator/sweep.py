"""Grids of experiments (the proposal's ablations) on Ray Tune: each trial is one run.

A sweep file (TOML):

    name = "ablation"        # runs are named "<name>/<point>", which makes the sweep resumable
    preset = "quick"         # the base of every point
    workers = 2              # trainings in flight per trial
    concurrent = 1           # trials at once

    [base]                   # config fields shared by every point
    iterations = 4

    [grid]                   # the cartesian product of these (dotted keys reach nested fields)
    features = [["fall", "torque"], ["fall", "torque", "progress"]]
    augmentation = [false, true]
    demonstrations = ["models", "trajectories"]

Every point is validated before anything runs. A point's run is the newest run of its name whose
stored config is the point's (`point_run`): running the same file again finds each point's run and
resumes the unfinished ones from the database, so an interrupted sweep loses only the trainings in
flight. A point whose run was created with another config stops the sweep (`changed_points`,
exit 2) unless `sweep --force`, which keeps the old run and gives the point a new one. Each trial
reports every updated iteration to Tune (`TuneObserver`), so Tune's loggers and schedulers follow
the runs (docs/DESIGN-NOTES.md, "Sweeps on Ray Tune"). Points that share trainings (the novices,
and the iterations before their configs make a difference) train them once: a later point's job
takes the earlier one's model (`reuse_trainings`). With `concurrent > 1`, two points may train the
same thing at the same time; `concurrent = 1` with more `workers` shares the most.
`bench/ablation.toml` is the proposal's ablation.
"""

from __future__ import annotations

import itertools
import json
import tomllib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError
from sqlalchemy import Engine

from db import repository as repo
from db.engine import make_engine, session_scope
from db.states import RunState
from orchestrator.config import ConfigError, ExperimentConfig, deep_merge
from orchestrator.loading import build_config, nest_dotted
from orchestrator.progress import IterationSummary, NullObserver
from orchestrator.summaries import run_status, run_summary
from orchestrator.tracking import (
    MLFLOW_EXPERIMENT,
    Tracked,
    TrackedRun,
    iteration_metrics,
    mlflow_uri,
    open_trackers,
)

if TYPE_CHECKING:
    from orchestrator.jobs import Dispatcher


class SweepFile(BaseModel):
    """A sweep file, validated."""

    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)

    name: str = Field(min_length=1, pattern=r"^[A-Za-z0-9_.-]+$")
    """The sweep's name; its runs are named `<name>/<point>`."""
    preset: str = "quick"
    """The preset every point starts from."""
    workers: int = Field(default=2, ge=1)
    """Trainings in flight per trial."""
    concurrent: int = Field(default=1, ge=1)
    """Trials (runs) at once."""
    base: dict[str, Any] = Field(default_factory=dict)
    """Config fields shared by every point."""
    grid: dict[str, list[Any]] = Field(min_length=1)
    """Field -> the values to try; the sweep runs their cartesian product."""


@dataclass(frozen=True)
class Point:
    label: str
    values: dict[str, Any]
    config: ExperimentConfig


def _show(value: Any) -> str:
    return "+".join(map(str, value)) if isinstance(value, list) else str(value).lower()


def _label(values: dict[str, Any]) -> str:
    return ",".join(f"{key}={_show(value)}" for key, value in values.items())


def load_sweep(path: Path, *, trackers: Sequence[str] = ()) -> tuple[SweepFile, list[Point]]:
    """The sweep and its points, every point's config validated (ConfigError otherwise);
    `trackers` (`sweep --tracker`) are added to every point's."""
    if not path.is_file():
        raise ConfigError(f"sweep file {str(path)!r} does not exist")
    try:
        sweep = SweepFile.model_validate(tomllib.loads(path.read_text()))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"sweep file {str(path)!r} is not valid TOML: {exc}") from None
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(map(str, first["loc"]))
        raise ConfigError(f"invalid sweep file: {where}: {first['msg']}") from None
    points = []
    keys = list(sweep.grid)
    for combo in itertools.product(*(sweep.grid[k] for k in keys)):
        values = dict(zip(keys, combo, strict=True))
        overrides = deep_merge(sweep.base, nest_dotted(values))
        label = _label(values)
        overrides["name"] = f"{sweep.name}/{label}"
        try:
            config = build_config(preset=sweep.preset, overrides=overrides)
        except ConfigError as exc:
            raise ConfigError(f"sweep point {label}: {exc}") from None
        added = list(dict.fromkeys([*config.trackers, *trackers]))
        points.append(Point(label, values, config.model_copy(update={"trackers": added})))
    return sweep, points


def trial(config: dict[str, Any], *, db: str, storage: str, workers: int) -> None:
    """One Tune trial (a function trainable): run its point, one `tune.report` per updated
    iteration, then one with the run's summary. `db`, `storage` and `workers` are the sweep's
    (`tune.with_parameters`: not in the trial's config, which Tune's loggers write out, MLflow
    included, and a database URL may hold a password)."""
    from ray import tune

    tune.report(
        run_point(
            config["point"], db=db, storage=Path(storage), workers=workers, report=tune.report
        )
    )


def run_point(
    point: dict[str, Any],
    *,
    db: str,
    storage: Path,
    workers: int,
    report: Callable[[dict[str, Any]], object],
) -> dict[str, Any]:
    """Drive the point's run to the end on the trial's Ray, reporting each updated iteration.

    Runs inside a Ray actor: the dispatcher finds Ray initialised and submits the trainings as
    tasks of the same cluster.
    """
    from db.schema import upgrade
    from orchestrator.dispatcher import RayDispatcher

    engine = make_engine(db)
    upgrade(engine)
    return drive_point(
        engine,
        ExperimentConfig.model_validate(point["config"]),
        storage_root=storage,
        dispatcher=RayDispatcher(workers=workers),
        report=report,
    )


def drive_point(
    engine: Engine,
    config: ExperimentConfig,
    *,
    storage_root: Path,
    dispatcher: Dispatcher,
    report: Callable[[dict[str, Any]], object],
) -> dict[str, Any]:
    """Drive the point's run (`point_run`) to the end, `report` each of its updated iterations
    (`TuneObserver`), log it to its trackers (the run's stored ones and the point's), and return
    its summary (`run_summary`).

    A done run is driven too: the coordinator finds nothing to do, and its observer still gets
    the run's iterations, so that a rerun of the sweep reports them to Tune again."""
    from orchestrator.coordinator import Coordinator

    run_id = point_run(engine, config, storage_root=storage_root)
    run = TrackedRun.of(engine, run_id, storage_root)
    names = run.trackers(config.trackers)
    with Tracked(TuneObserver(report), open_trackers(names, run)) as observer:
        Coordinator(
            engine,
            run_id,
            storage_root=storage_root,
            dispatcher=dispatcher,
            observer=observer,
            tensorboard="tensorboard" in names,
        ).drive()
    with session_scope(engine) as session:
        return run_summary(run_status(session, run_id))


def point_run(engine: Engine, config: ExperimentConfig, *, storage_root: Path) -> int:
    """The point's run: the newest run named as the point, when its stored config is the
    point's; otherwise a new one (`sweep --force` has let a changed point through: the older run
    is left as it is, and from now on this one is the point's)."""
    from orchestrator.coordinator import create_run

    if config.name is None:
        # `load_sweep` names every point: the name is how a rerun finds the point's run.
        raise ConfigError("a sweep point's config has no name")
    with session_scope(engine) as session:
        run_id = repo.run_id_by_name(session, config.name)
        if run_id is not None and not config_changes(repo.get_run(session, run_id).config, config):
            return run_id
    return create_run(engine, config, storage_root=storage_root)


class TuneObserver(NullObserver):
    """The coordinator's observer in a trial: each updated iteration of the run to `report`
    (`tune.report`), once, oldest first; those updated before the trial began (a resumed or a
    finished point) first, so that every sweep's Tune history has one result per iteration.

    `tune.report` blocks until Tune's driver has taken the result, and ends the trial (SystemExit
    in this thread) when a scheduler stops it: not a thing to do inside the transaction that
    writes an update, where `iteration` is called. So a new iteration is reported when the next
    stage starts (its transaction has committed by then) or when the drive ends.
    """

    def __init__(self, report: Callable[[dict[str, Any]], object]) -> None:
        self.report = report
        self.pending: list[IterationSummary] = []
        """updated iterations whose transaction may not have committed yet"""

    def started(self, past: Sequence[IterationSummary]) -> None:
        for summary in past:
            self.report(tune_metrics(summary))

    def iteration(self, summary: IterationSummary) -> None:
        self.pending.append(summary)

    def stage(self, text: str, *, jobs: int) -> None:
        self._report_pending()

    def finished(self, state: RunState, result: Mapping[str, Any] | None) -> None:
        self._report_pending()

    def _report_pending(self) -> None:
        while self.pending:
            self.report(tune_metrics(self.pending.pop(0)))


def tune_metrics(summary: IterationSummary) -> dict[str, Any]:
    """What Tune gets of an updated iteration: its index and the trackers' MinSub scalars
    (`minsub/gamma`, `minsub/J`, `minsub/chosen_return`, `minsub/w/<feature>`, ...)."""
    return {"run": summary.run_id, "iteration": summary.index, **iteration_metrics(summary)}


WATCHING_FIELDS = frozenset({"trackers"})
"""Config fields that change who watches a run, not what it computes (no decision, no job key):
a point whose run differs from it only there is still that run (its trackers are added)."""
ABSENT = object()
"""The value in a `config_changes` entry of a field that only one of the two configs has."""


def config_changes(stored: dict[str, Any], wanted: ExperimentConfig) -> list[tuple[str, Any, Any]]:
    """The fields (dotted names) in which a run's stored config differs from `wanted`:
    (name, stored value, wanted value), in `wanted`'s field order.

    The stored config is validated first, so that a field added to `ExperimentConfig` since the
    run was created compares at its default instead of as a change; `WATCHING_FIELDS` are not
    compared."""
    old, new = (
        _leaves(config.model_dump(mode="json", exclude=set(WATCHING_FIELDS)))
        for config in (ExperimentConfig.model_validate(stored), wanted)
    )
    names = [*new, *(name for name in old if name not in new)]
    return [
        (name, old.get(name, ABSENT), new.get(name, ABSENT))
        for name in names
        if old.get(name, ABSENT) != new.get(name, ABSENT)
    ]


def _leaves(value: Any, prefix: str = "") -> dict[str, Any]:
    """A JSON value by dotted name: objects and lists of objects (`pool.novices.0.timesteps`)
    are opened, anything else (a list of feature names) is one value."""
    if isinstance(value, dict) and value:
        children: Iterable[tuple[Any, Any]] = value.items()
    elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
        children = enumerate(value)
    else:
        return {prefix: value}
    leaves: dict[str, Any] = {}
    for key, child in children:
        leaves |= _leaves(child, f"{prefix}.{key}" if prefix else str(key))
    return leaves


def change_text(change: tuple[str, Any, Any]) -> str:
    """`name: old -> new`, the values as JSON (true, ["fall", "torque"]: near a sweep file's
    TOML)."""
    name, old, new = change
    shown = ["(absent)" if v is ABSENT else json.dumps(v) for v in (old, new)]
    return f"{name}: {shown[0]} -> {shown[1]}"


@dataclass(frozen=True)
class ChangedPoint:
    """A point whose run exists with another config than the sweep file now gives it."""

    label: str
    run_id: int
    changes: list[tuple[str, Any, Any]]


def changed_points(engine: Engine, points: list[Point]) -> list[ChangedPoint]:
    """The points whose run (the newest of the point's name) has another stored config."""
    changed = []
    with session_scope(engine) as session:
        for point in points:
            assert point.config.name is not None  # load_sweep names every point
            run_id = repo.run_id_by_name(session, point.config.name)
            if run_id is None:
                continue
            changes = config_changes(repo.get_run(session, run_id).config, point.config)
            if changes:
                changed.append(ChangedPoint(point.label, run_id, changes))
    return changed


SUMMARY_COLUMNS = (
    "run",
    "state",
    "iterations",
    "best_gamma",
    "best_return",
    "last_gamma",
    "last_return",
    "reused_jobs",
)
"""The columns of `run_summary` in the sweep's table, after the grid's."""


def tune_callbacks(trackers: Iterable[str], *, sweep: SweepFile, storage: Path) -> list[Any]:
    """Tune's own loggers for the trackers asked for: every trial's results (one per iteration,
    `TuneObserver`) to TensorBoard beside Tune's other files (`<storage>/tune/<sweep>/<trial>`),
    or to MLflow, one MLflow run per trial in the experiment `minsub-orch sweep <name>` at the
    trackers' URI (`tracking.mlflow_uri`). The runs' own trackers log each run as `launch` does."""
    from ray.air.integrations.mlflow import MLflowLoggerCallback
    from ray.tune.logger import TBXLoggerCallback

    callbacks: list[Any] = []
    for name in dict.fromkeys(trackers):
        if name == "tensorboard":
            callbacks.append(TBXLoggerCallback())
        elif name == "mlflow":
            callbacks.append(
                MLflowLoggerCallback(
                    tracking_uri=mlflow_uri(storage),
                    experiment_name=f"{MLFLOW_EXPERIMENT} sweep {sweep.name}",
                    tags={"minsub_orch.sweep": sweep.name},
                )
            )
    return callbacks


def run_sweep(
    sweep: SweepFile, points: list[Point], *, db: str, storage: Path, address: str | None
) -> list[dict[str, Any]]:
    """Run every point as a Ray Tune trial (grid search); returns one summary row per point."""
    import ray
    from ray import tune

    from orchestrator.dispatcher import init_ray

    # One more CPU than the trainings use, for the (idle) trial actors.
    started = init_ray(address=address, num_cpus=sweep.workers * sweep.concurrent + 1)
    trial_points = [
        {
            "config": p.config.model_dump(mode="json"),
            "label": p.label,
            "values": {key: _show(value) for key, value in p.values.items()},
        }
        for p in points
    ]
    shared = {"db": db, "storage": str(storage.resolve()), "workers": sweep.workers}
    tuner = tune.Tuner(
        # The trial is a coordinator: it holds next to no CPU, its trainings do.
        tune.with_resources(tune.with_parameters(trial, **shared), {"cpu": 0.01}),
        param_space={"point": tune.grid_search(trial_points)},
        tune_config=tune.TuneConfig(max_concurrent_trials=sweep.concurrent),
        run_config=tune.RunConfig(
            name=sweep.name,
            storage_path=str((storage / "tune").resolve()),
            verbose=0,
            callbacks=tune_callbacks(
                [name for p in points for name in p.config.trackers], sweep=sweep, storage=storage
            ),
        ),
    )
    try:
        results = tuner.fit()
    finally:
        if started:
            ray.shutdown()
    rows = []
    for index in range(len(results)):
        result = results[index]
        point: dict[str, Any] = (
            result.config["point"] if result.config else {"label": "?", "values": {}}
        )
        metrics = result.metrics or {}
        # One column per grid key, so that a wide grid still reads as a table.
        row: dict[str, Any] = {"label": point["label"], **point["values"]} | {
            k: metrics.get(k) for k in SUMMARY_COLUMNS
        }
        if result.error is not None:
            row["state"] = f"error: {type(result.error).__name__}"
        rows.append(row)
    order = {p.label: i for i, p in enumerate(points)}
    rows.sort(key=lambda r: order.get(r["label"], len(order)))
    return [{k: v for k, v in r.items() if k != "label"} for r in rows]

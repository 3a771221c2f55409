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

Every point is validated before anything runs. Running the same file again skips the points whose
run is done and resumes the others from the database, so an interrupted sweep loses only the
trainings in flight. Points that share trainings (the novices, and the iterations before their
configs make a difference) train them once: a later point's job takes the earlier one's model
(`reuse_trainings`). With `concurrent > 1`, two points may train the same thing at the same time;
`concurrent = 1` with more `workers` shares the most. `bench/ablation.toml` is the proposal's
ablation.
"""

from __future__ import annotations

import itertools
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError
from sqlalchemy import select

from db.engine import make_engine, session_scope
from db.models import Run
from orchestrator.config import ConfigError, ExperimentConfig, build_config, deep_merge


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


def _nest(dotted: dict[str, Any]) -> dict[str, Any]:
    nested: dict[str, Any] = {}
    for key, value in dotted.items():
        node = nested
        *parents, leaf = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return nested


def _show(value: Any) -> str:
    return "+".join(map(str, value)) if isinstance(value, list) else str(value).lower()


def _label(values: dict[str, Any]) -> str:
    return ",".join(f"{key}={_show(value)}" for key, value in values.items())


def load_sweep(path: Path) -> tuple[SweepFile, list[Point]]:
    """The sweep and its points, every point's config validated (ConfigError otherwise)."""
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
        overrides = deep_merge(sweep.base, _nest(values))
        label = _label(values)
        overrides["name"] = f"{sweep.name}/{label}"
        try:
            config = build_config(preset=sweep.preset, overrides=overrides)
        except ConfigError as exc:
            raise ConfigError(f"sweep point {label}: {exc}") from None
        points.append(Point(label, values, config))
    return sweep, points


def _find_run(db: str, name: str) -> int | None:
    with session_scope(make_engine(db)) as session:
        return session.scalar(select(Run.id).where(Run.name == name).order_by(Run.id))


def trial(config: dict[str, Any]) -> None:
    """One Tune trial (a function trainable): run its point, report the summary."""
    from ray import tune

    tune.report(run_point(config["point"]))


def run_point(params: dict[str, Any]) -> dict[str, Any]:
    """Find the point's run (or create it), drive it to the end, summarise it.

    Runs inside a Ray actor: the dispatcher finds Ray initialised and submits the trainings as
    tasks of the same cluster.
    """
    from db.schema import upgrade
    from orchestrator.coordinator import Coordinator, create_run
    from orchestrator.dispatcher import RayDispatcher
    from orchestrator.reports import run_status

    config = ExperimentConfig.model_validate(params["config"])
    engine = make_engine(params["db"])
    upgrade(engine)
    assert config.name is not None
    run_id = _find_run(params["db"], config.name)
    if run_id is None:
        run_id = create_run(engine, config)
    with session_scope(engine) as session:
        state = run_status(session, run_id)["state"]
    if state != "done":
        dispatcher = RayDispatcher(workers=params["workers"])
        Coordinator(
            engine, run_id, storage_root=Path(params["storage"]), dispatcher=dispatcher
        ).drive()
    with session_scope(engine) as session:
        return summarise(run_status(session, run_id))


def summarise(status: dict[str, Any]) -> dict[str, Any]:
    """The row of the sweep's summary table for one run."""
    done = [it for it in status["iterations"] if it["state"] == "updated"]
    best = next((it for it in done if it["chosen_model"] == status["best_model"]), None)
    return {
        "run": status["id"],
        "state": status["state"],
        "iterations": len(done),
        "best_gamma": best["gamma"] if best else None,
        "best_return": best["chosen_return"] if best else None,
        "last_gamma": done[-1]["gamma"] if done else None,
        "last_return": done[-1]["chosen_return"] if done else None,
        "reused_jobs": status["reused_jobs"],
    }


def run_sweep(
    sweep: SweepFile, points: list[Point], *, db: str, storage: Path, address: str | None
) -> list[dict[str, Any]]:
    """Run every point as a Ray Tune trial (grid search); returns one summary row per point."""
    import ray
    from ray import tune

    started = not ray.is_initialized()
    if started:
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            # One more CPU than the trainings use, for the (idle) trial actors.
            ray.init(
                num_cpus=sweep.workers * sweep.concurrent + 1,
                include_dashboard=False,
                log_to_driver=False,
            )
    trial_params = [
        {
            "config": p.config.model_dump(mode="json"),
            "db": db,
            "storage": str(storage.resolve()),
            "workers": sweep.workers,
            "label": p.label,
            "values": {key: _show(value) for key, value in p.values.items()},
        }
        for p in points
    ]
    tuner = tune.Tuner(
        # The trial is a coordinator: it holds next to no CPU, its trainings do.
        tune.with_resources(trial, {"cpu": 0.01}),
        param_space={"point": tune.grid_search(trial_params)},
        tune_config=tune.TuneConfig(max_concurrent_trials=sweep.concurrent),
        run_config=tune.RunConfig(
            name=sweep.name, storage_path=str((storage / "tune").resolve()), verbose=0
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
        row = {"label": point["label"], **point["values"]} | {
            k: metrics.get(k)
            for k in (
                "run",
                "state",
                "iterations",
                "best_gamma",
                "best_return",
                "last_gamma",
                "last_return",
                "reused_jobs",
            )
        }
        if result.error is not None:
            row["state"] = f"error: {type(result.error).__name__}"
        rows.append(row)
    order = {p.label: i for i, p in enumerate(points)}
    rows.sort(key=lambda r: order.get(r["label"], len(order)))
    return [{k: v for k, v in r.items() if k != "label"} for r in rows]

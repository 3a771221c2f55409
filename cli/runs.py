"""Commands that drive runs: `launch`, `resume` and `sweep`."""

from __future__ import annotations

import shlex
import signal
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager, nullcontext, redirect_stdout
from functools import partial
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Annotated

import typer

from cli.common import (
    DISK_FULL,
    RAY_LOST,
    STORAGE_FAILED,
    AddressOption,
    DbOption,
    PresetOption,
    StorageOption,
    TrackerOption,
    WorkersOption,
    fail,
    user_errors,
)
from cli.console import console, errors, fmt
from cli.output import FormatOption, OutputFormat, print_rows
from db.states import RunState

# SQLAlchemy and the orchestrator are imported by each command, not here: `cli.app` imports
# this module for every command, `config show` and `--help` included.
if TYPE_CHECKING:
    from sqlalchemy import Engine, exc

    from orchestrator.artifacts import ArtifactWriteError
    from orchestrator.tracking import TrackedRun


def _resume_command(run_id: int, db: str | None, storage: Path | None) -> str:
    """`minsub-orch resume N` with what the user gave, so that it finds the same database and
    artifacts."""
    return shlex.join(
        ["minsub-orch", "resume", str(run_id)]
        + (["--db", db] if db else [])
        + (["--storage", str(storage)] if storage else [])
    )


@contextmanager
def _resumable(run_id: int, db: str | None, storage: Path | None) -> Iterator[None]:
    """Ctrl-C (or SIGTERM) anywhere in the body, from the moment run `run_id` exists: say how to
    resume it and exit 130. What the coordinator had not started is left as it was (a `created`
    run), which `resume` drives as any other."""
    # `docker stop` and batch schedulers send SIGTERM: stop as cleanly as on Ctrl-C.
    previous = signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        yield
    except KeyboardInterrupt:
        errors.print(
            "\ninterrupted: finished trainings are stored; continue with\n  "
            + _resume_command(run_id, db, storage)
        )
        raise typer.Exit(130) from None
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextmanager
def _interrupts_held(what: str) -> Iterator[None]:
    """Hold Ctrl-C and SIGTERM off during the body (Ray's start), then raise the
    KeyboardInterrupt: Ray interrupted half-way through its start leaves processes and threads
    half made, and the interpreter's exit crashed on them (a segfault, once). A second Ctrl-C
    does not wait."""
    held: list[int] = []

    def hold(signum: int, _frame: FrameType | None) -> None:
        if held:
            raise KeyboardInterrupt
        held.append(signum)
        errors.print(f"interrupted: stopping once {what} (Ctrl-C again: at once)")

    previous = {number: signal.signal(number, hold) for number in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)
    if held:
        raise KeyboardInterrupt


def _drive(
    engine: Engine,
    run_id: int,
    *,
    workers: int,
    address: str | None,
    storage: Path | None,
    db: str | None,
    trackers: Sequence[str] = (),
) -> None:
    """Drive run `run_id` to its end with progress bars, and log it to the config's trackers and
    `trackers`; then print its one-line summary; exit 1 if it failed, `STORAGE_FAILED` when the
    database or an artifact write fails (after saying how to resume). The caller holds it in
    `_resumable`, for Ctrl-C and SIGTERM."""
    from sqlalchemy import exc

    from cli.console import RichProgress
    from orchestrator.artifacts import ArtifactWriteError, storage_root
    from orchestrator.cluster import RayLostError
    from orchestrator.coordinator import Coordinator
    from orchestrator.dispatcher import RayDispatcher
    from orchestrator.tracking import Tracked, TrackedRun, check_trackers, open_trackers

    root = storage_root(storage, db=db)
    run = TrackedRun.of(engine, run_id, root)
    names = run.trackers(trackers)
    with user_errors():
        check_trackers(names)
        with _interrupts_held("Ray has started"):
            dispatcher = RayDispatcher(workers=workers, address=address)
    try:
        with (
            RichProgress(iterations=int(run.config["iterations"])) as bars,
            Tracked(
                bars, open_trackers(names, run, artifacts=partial(_pictures, engine, run))
            ) as observer,
            user_errors(),
        ):
            coordinator = Coordinator(
                engine,
                run_id,
                storage_root=root,
                dispatcher=dispatcher,
                observer=observer,
                tensorboard="tensorboard" in names,
            )
            state = coordinator.drive()
    except (exc.OperationalError, ArtifactWriteError) as err:
        what, kept, when = _storage_failure(err)
        fail(
            f"run {run_id} stopped: {what}; {kept} kept: once {when} again, continue with "
            f"`{_resume_command(run_id, db, storage)}`",
            code=STORAGE_FAILED,
        )
    except RayLostError as err:
        fail(
            f"run {run_id} interrupted: this machine's Ray stopped ({err}); finished trainings "
            f"are stored: continue with `{_resume_command(run_id, db, storage)}`",
            code=RAY_LOST,
        )
    _print_end(engine, run_id, state)


def _print_end(engine: Engine, run_id: int, state: RunState) -> None:
    """A driven run's result and one-line summary; exit 1 if it failed."""
    from db.engine import session_scope
    from orchestrator.summaries import result_text, run_status, run_summary

    with session_scope(engine) as session:
        status = run_status(session, run_id)
    if state == RunState.FAILED:
        fail(f"run {run_id} failed: {status['message']}", code=1)
    summary = run_summary(status)
    # The best learner need not be the last one: say which iteration and gamma each has.
    best_text = (
        f"best model {summary['best_model']} (iteration {summary['best_iteration']}, "
        f"gamma {fmt(summary['best_gamma'])})"
        if summary["best_iteration"] is not None
        else "no best model"
    )
    last_text = (
        f"last gamma {fmt(summary['last_gamma'])}" if summary["iterations"] else "no iteration"
    )
    if status["result"]:
        console.print(result_text(status["result"]))
    console.print(
        f"run {run_id} {state}: {summary['iterations']} iteration(s), {best_text}, {last_text}"
    )


def _storage_failure(err: exc.OperationalError | ArtifactWriteError) -> tuple[str, str, str]:
    """A failed write in words: what failed, what of the run is kept, and when to try again."""
    from sqlalchemy import exc

    if isinstance(err, exc.OperationalError):
        reason = str(err.orig).strip().splitlines()[0]
        return f"the database failed ({reason})", "what it stored is", "it works"
    full = err.errno in DISK_FULL
    what = "the storage is full" if full else "the storage failed"
    return (
        f"{what} ({err.strerror}: {err.filename})",
        "finished trainings are",
        "there is space" if full else "it works",
    )


def _pictures(engine: Engine, run: TrackedRun) -> list[Path]:
    """What the MLflow tracker stores with a done run: the `plot` figure and a GIF of the best
    model's rollout (seed 0), written into the run's storage folder."""
    from cli.plots import save_figure, stored_run_figure
    from db.engine import session_scope
    from db.repository import get_run
    from orchestrator.standalone import render_model

    plot, gif = run.folder / "plot.png", run.folder / "best.gif"
    with session_scope(engine) as session:
        save_figure(stored_run_figure(session, run.run_id), plot)
        best_model = get_run(session, run.run_id).best_model_id
    if best_model is None:  # no iteration was updated
        return [plot]
    render_model(engine, best_model, gif)
    return [plot, gif]


def launch(
    config: Annotated[Path | None, typer.Option("--config", help="A TOML config file.")] = None,
    preset: PresetOption = None,
    workers: WorkersOption = 2,
    address: AddressOption = None,
    db: DbOption = None,
    storage: StorageOption = None,
    set_: Annotated[
        list[str] | None,
        typer.Option("--set", help="Override a config field: key=value (repeatable)."),
    ] = None,
    tracker: TrackerOption = None,
) -> None:
    """Create a run and drive it to the end, with progress bars; prints the run id first.

    When the output is not a terminal, the first line is the bare run id, for scripts."""
    from sqlalchemy import exc

    from db.open import open_writable
    from orchestrator.artifacts import ArtifactWriteError, storage_root
    from orchestrator.cluster import check_address
    from orchestrator.coordinator import create_run
    from orchestrator.loading import load_config, parse_sets
    from orchestrator.tracking import check_trackers

    with user_errors():
        experiment, _ = load_config(preset=preset, file=config, overrides=parse_sets(set_ or []))
        trackers = list(dict.fromkeys([*experiment.trackers, *(tracker or [])]))
        experiment = experiment.model_copy(update={"trackers": trackers})
        check_trackers(experiment.trackers)
        if address:
            check_address(address)
        engine = open_writable(db)
        try:
            run_id = create_run(engine, experiment, storage_root=storage_root(storage, db=db))
        except (exc.OperationalError, ArtifactWriteError) as err:
            # The run's row and its demonstrators' are one transaction: it rolled back.
            what, _, when = _storage_failure(err)
            fail(
                f"launch stopped: {what}; no run was created: once {when} again, launch again",
                code=STORAGE_FAILED,
            )
    with _resumable(run_id, db, storage):
        if not console.is_terminal:
            typer.echo(run_id)
        console.print(
            f"run id: [bold]{run_id}[/]  ({experiment.name or 'unnamed'}, {experiment.env_id})"
        )
        _drive(engine, run_id, workers=workers, address=address, storage=storage, db=db)


def resume(
    run_id: int,
    workers: WorkersOption = 2,
    address: AddressOption = None,
    db: DbOption = None,
    storage: StorageOption = None,
    tracker: TrackerOption = None,
) -> None:
    """Continue an interrupted, crashed or failed run from the database (its trackers continue
    their own runs; `--tracker` adds one for this drive, which logs the iterations done before
    too)."""
    from db.engine import session_scope
    from db.open import open_existing
    from db.repository import get_run
    from orchestrator.cluster import check_address
    from orchestrator.tracking import check_trackers

    with user_errors():
        check_trackers(tracker or [])
        if address:
            check_address(address)
        engine = open_existing(db, upgrade_schema=True)
        with session_scope(engine) as session:
            state = get_run(session, run_id).state
    if state == RunState.DONE:
        console.print(f"run {run_id} is already done")
        return
    with _resumable(run_id, db, storage):
        console.print(f"resuming run [bold]{run_id}[/] (was {state})")
        _drive(
            engine,
            run_id,
            workers=workers,
            address=address,
            storage=storage,
            db=db,
            trackers=tracker or [],
        )


def sweep(
    file: Annotated[Path, typer.Argument(help="A sweep file (TOML, see orchestrator/sweep.py).")],
    address: AddressOption = None,
    db: DbOption = None,
    storage: StorageOption = None,
    output: FormatOption = OutputFormat.TABLE,
    tracker: TrackerOption = None,
    force: Annotated[
        bool,
        typer.Option(
            "--force",
            help="Run the points whose run was created with another config than the file now "
            "gives them: each such run is left as it is, and the point gets a new run of the "
            "same name, which the sweep follows from then on (with reuse_trainings it takes the "
            "old run's trainings where they are the same). Without it, such points stop the "
            "sweep before anything runs (exit 2). Trackers do not count as a change.",
        ),
    ] = False,
) -> None:
    """A grid of experiments on Ray Tune, each trial one run in the same database; running the
    same file again resumes it. Prints a summary table at the end.

    Each trial reports every updated iteration to Tune (`tune.report`), so Tune's loggers and
    schedulers see the run's progress; `--tracker` logs each run as `launch` does and adds
    Tune's own logger of the trials' results (TensorBoard, MLflow). The summary has one row per
    point; with `--format json` or `csv` it is all that goes to standard output (the progress
    goes to standard error)."""
    from db.engine import resolve_url
    from db.open import open_writable
    from orchestrator.artifacts import storage_root
    from orchestrator.cluster import check_address
    from orchestrator.sweep import change_text, changed_points, load_sweep, run_sweep
    from orchestrator.tracking import check_trackers

    with user_errors():
        spec, points = load_sweep(file, trackers=tracker or [])
        check_trackers(dict.fromkeys(name for p in points for name in p.config.trackers))
        if address:
            check_address(address)
        changed = changed_points(open_writable(db), points)
    for point in changed:
        errors.print(
            f"point {point.label}: run {point.run_id} was created with another config:",
            highlight=False,
            markup=False,
        )
        for change in point.changes:
            errors.print(f"  {change_text(change)}", highlight=False, markup=False)
    if changed and not force:
        fail(
            f"{len(changed)} point(s) changed since their runs were created; nothing was run. "
            "Pass --force to leave those runs as they are and give each such point a new run"
        )
    if changed:
        errors.print(f"--force: {len(changed)} point(s) get a new run; their old runs are kept")
    for_people = output == OutputFormat.TABLE
    (console if for_people else errors).print(
        f"sweep {spec.name}: {len(points)} point(s), {spec.concurrent} at once"
    )
    # Tune prints its own tables: to stderr, when stdout is for the summary alone.
    with nullcontext() if for_people else redirect_stdout(sys.stderr):
        rows = run_sweep(
            spec,
            points,
            db=resolve_url(db),
            storage=storage_root(storage, db=db),
            address=address,
        )
    print_rows(rows, output, title=f"sweep {spec.name}")
    # A trial that raised has "error: ..." as its state, one that never reported None.
    if any(str(r["state"]) != RunState.DONE for r in rows):
        fail("some points did not finish; run the same command again to resume them", code=1)

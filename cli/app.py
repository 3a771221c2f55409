"""The `minsub-orch` command line: parses, calls orchestrator and db, renders with rich.

Bad input (a config that does not validate, an unknown environment or feature, a database of an
unknown schema, a run that does not exist, an unreachable cluster) gets one clear line on stderr
and exit code 2, before anything is written.
"""

from __future__ import annotations

import csv
import io
import json
import signal
import sys
import tomllib
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any, NoReturn

import typer
from sqlalchemy import Engine, exc, text

from cli.console import console, errors, fmt, per_feature_table
from db.engine import make_engine, make_readonly_engine, resolve_url, session_scope
from db.repository import RunLockedError, RunNotFoundError
from db.schema import SchemaError, check_schema, upgrade
from orchestrator.config import (
    DEFAULT_PRESET,
    ConfigError,
    ExperimentConfig,
    build_config,
    config_to_toml,
)

app = typer.Typer(
    help="MinSub IOC on Ray: superhuman RL from novice demonstrations, state in SQL.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
config_app = typer.Typer(help="Show or check a config.", no_args_is_help=True)
app.add_typer(config_app, name="config")
db_app = typer.Typer(help="The database itself.", no_args_is_help=True)
app.add_typer(db_app, name="db")

BAD_INPUT = 2

DbOption = Annotated[
    str | None,
    typer.Option(
        "--db", help="SQLAlchemy URL or SQLite path [env: MINSUB_DB; default ./minsub.db]"
    ),
]
StorageOption = Annotated[
    Path | None,
    typer.Option("--storage", help="Artifact folder [env: MINSUB_STORAGE; default ./minsub-runs]"),
]
WorkersOption = Annotated[
    int, typer.Option("--workers", min=1, help="Trainings at once (one CPU each).")
]
AddressOption = Annotated[
    str | None,
    typer.Option(
        "--address",
        envvar="RAY_ADDRESS",
        help="An existing Ray cluster (host:port); default: a local Ray.",
    ),
]


def fail(message: str, code: int = BAD_INPUT) -> NoReturn:
    errors.print(f"[bold red]error:[/] {message}", highlight=False)
    raise typer.Exit(code)


@contextmanager
def user_errors() -> Iterator[None]:
    """Turn the errors a user can cause into one line and exit code 2."""
    from orchestrator.dispatcher import ClusterUnreachableError

    try:
        yield
    except (
        ConfigError,
        SchemaError,
        RunNotFoundError,
        RunLockedError,
        ClusterUnreachableError,
    ) as err:
        fail(str(err))
    except FileNotFoundError as err:
        fail(str(err))


def writable_engine(db: str | None) -> Engine:
    engine = make_engine(db)
    try:
        upgrade(engine)
    except exc.OperationalError as err:
        fail(f"cannot open database {resolve_url(db)}: {err.orig}")
    return engine


def open_existing(db: str | None) -> Engine:
    url = resolve_url(db)
    if url.startswith("sqlite:///") and not Path(url.removeprefix("sqlite:///")).exists():
        fail(f"database {url} does not exist (launch a run first, or pass --db)")
    return make_engine(db)


def existing_engine(db: str | None, *, upgrade_schema: bool = False) -> Engine:
    """An engine on a database that must already hold minsub-orch data: at the head schema
    for the read commands, brought to it with `upgrade_schema` (resume, `db upgrade`)."""
    engine = open_existing(db)
    check_schema(engine, allow_empty=False, require_head=not upgrade_schema)
    if upgrade_schema:
        upgrade(engine)
    return engine


def parse_sets(values: list[str]) -> dict[str, Any]:
    """`--set a.b=value` pairs into a nested dict; values are TOML (`3`, `0.1`, `"x"`, `[1, 2]`),
    and anything that is not TOML is taken as a string."""
    result: dict[str, Any] = {}
    for item in values:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"--set expects key=value, got {item!r}")
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw
        node = result
        *parents, leaf = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return result


def base_preset(preset: str | None, config: Path | None) -> str:
    """The preset a config builds on: the flag, else the file's `preset`, else the default."""
    if preset:
        return preset
    if config is not None and config.is_file():
        named = tomllib.loads(config.read_text()).get("preset")
        if isinstance(named, str):
            return named
    return DEFAULT_PRESET


def load_config(preset: str | None, config: Path | None, sets: list[str]) -> ExperimentConfig:
    return build_config(preset=preset, file=config, overrides=parse_sets(sets))


def _drive(
    engine: Engine,
    run_id: int,
    *,
    workers: int,
    address: str | None,
    storage: Path | None,
    db: str | None,
) -> None:
    from cli.console import RichReporter
    from orchestrator.artifacts import storage_root
    from orchestrator.coordinator import Coordinator
    from orchestrator.dispatcher import RayDispatcher

    with user_errors():
        dispatcher = RayDispatcher(workers=workers, address=address)
    with session_scope(engine) as session:
        from db.repository import get_run

        iterations = int(get_run(session, run_id).config["iterations"])
    # `docker stop` and batch schedulers send SIGTERM: stop as cleanly as on Ctrl-C.
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        with RichReporter(iterations=iterations) as reporter, user_errors():
            coordinator = Coordinator(
                engine,
                run_id,
                storage_root=storage_root(storage),
                dispatcher=dispatcher,
                reporter=reporter,
            )
            state = coordinator.drive()
    except KeyboardInterrupt:
        again = f"minsub-orch resume {run_id}" + (f" --db {db}" if db else "")
        errors.print(f"\ninterrupted: finished trainings are stored; continue with\n  {again}")
        raise typer.Exit(130) from None
    from orchestrator.reports import run_status

    with session_scope(engine) as session:
        status = run_status(session, run_id)
    if state == "failed":
        fail(f"run {run_id} failed: {status['message']}", code=1)
    done = [it for it in status["iterations"] if it["state"] == "updated"]
    best = next((it for it in done if it["chosen_model"] == status["best_model"]), None)
    # The best learner need not be the last one: say which iteration and gamma each has.
    best_text = (
        f"best model {status['best_model']} (iteration {best['index']}, gamma {fmt(best['gamma'])})"
        if best
        else "no best model"
    )
    last_text = f"last gamma {fmt(done[-1]['gamma'])}" if done else "no iteration"
    console.print(f"run {run_id} {state}: {len(done)} iteration(s), {best_text}, {last_text}")


@app.command()
def launch(
    config: Annotated[Path | None, typer.Option("--config", help="A TOML config file.")] = None,
    preset: Annotated[
        str | None, typer.Option("--preset", help="smoke | quick (default) | paper")
    ] = None,
    workers: WorkersOption = 2,
    address: AddressOption = None,
    db: DbOption = None,
    storage: StorageOption = None,
    set_: Annotated[
        list[str] | None,
        typer.Option("--set", help="Override a config field: key=value (repeatable)."),
    ] = None,
) -> None:
    """Create a run and drive it to the end, with progress bars; prints the run id first."""
    from orchestrator.coordinator import create_run
    from orchestrator.dispatcher import check_address

    with user_errors():
        experiment = load_config(preset, config, set_ or [])
        if address:
            check_address(address)
        engine = writable_engine(db)
        run_id = create_run(engine, experiment)
    console.print(
        f"run id: [bold]{run_id}[/]  ({experiment.name or 'unnamed'}, {experiment.env_id})"
    )
    _drive(engine, run_id, workers=workers, address=address, storage=storage, db=db)


@app.command()
def resume(
    run_id: int,
    workers: WorkersOption = 2,
    address: AddressOption = None,
    db: DbOption = None,
    storage: StorageOption = None,
) -> None:
    """Continue an interrupted, crashed or failed run from the database."""
    from orchestrator.dispatcher import check_address

    with user_errors():
        if address:
            check_address(address)
        engine = existing_engine(db, upgrade_schema=True)
        with session_scope(engine) as session:
            from db.repository import get_run

            state = get_run(session, run_id).state
    if state == "done":
        console.print(f"run {run_id} is already done")
        return
    console.print(f"resuming run [bold]{run_id}[/] (was {state})")
    _drive(engine, run_id, workers=workers, address=address, storage=storage, db=db)


@app.command()
def status(
    run_id: Annotated[int | None, typer.Argument(help="A run; all runs when left out.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
    db: DbOption = None,
) -> None:
    """Runs, or one run: iterations, w, alpha, support-vector counts, gamma, job states."""
    from orchestrator.reports import run_status, runs_overview

    with user_errors():
        engine = existing_engine(db)
        with session_scope(engine) as session:
            data: Any = (
                run_status(session, run_id) if run_id is not None else runs_overview(session)
            )
    if as_json:
        typer.echo(json.dumps(data, indent=2))
        return
    if run_id is None:
        console.print(rows_table("runs", data))
        return
    console.print(
        f"run [bold]{data['id']}[/] {data['name'] or ''}  state [bold]{data['state']}[/]  "
        f"env {data['env_id']}  seed {data['seed']}  best model {data['best_model']}"
    )
    if data["message"]:
        console.print(f"[red]{data['message']}[/]")
    reused = (
        f" ({data['reused_jobs']} reused from earlier trainings)" if data["reused_jobs"] else ""
    )
    console.print(
        "jobs: " + ", ".join(f"{k} {v}" for k, v in sorted(data["jobs"].items())) + reused
    )
    rows = []
    for it in data["iterations"]:
        row = {
            "t": it["index"],
            "state": it["state"],
            "gamma": it["gamma"],
            "J": it["subdominance"],
            "return": it["chosen_return"],
            "chosen": it["chosen_model"],
        }
        for f in data["features"]:
            count = (it["support_counts"] or {}).get(f, "-")
            row[f] = f"{fmt(it['weights'][f])} / {fmt(it['alphas'][f])} / {count}"
        rows.append(row)
    console.print("per feature: w_t / alpha_t / |SV_k|")
    console.print(rows_table("iterations", rows))


def rows_table(title: str, rows: list[dict[str, Any]]) -> Any:
    from rich.table import Table

    table = Table(title=title, title_justify="left")
    if not rows:
        table.add_column("(none)")
        return table
    for key in rows[0]:
        table.add_column(str(key), overflow="fold")
    for row in rows:
        table.add_row(
            *(
                "" if v is None else fmt(v) if not isinstance(v, dict) else json.dumps(v)
                for v in row.values()
            )
        )
    return table


@app.command()
def pool(
    run_id: int,
    iteration: Annotated[
        int | None, typer.Option("--iteration", help="After iteration T (-1: the initial pool).")
    ] = None,
    db: DbOption = None,
) -> None:
    """The working pool (demonstrations D) as it stood after iteration T."""
    from db.repository import get_run
    from orchestrator.reports import pool_at

    with user_errors():
        engine = existing_engine(db)
        with session_scope(engine) as session:
            members = pool_at(session, run_id, iteration)
            features = list(get_run(session, run_id).features)
    rows = [
        {
            "rank": m["rank"],
            "model": m["model"],
            "origin": m["origin"],
            "joined": m["joined"],
            **{f: (m["features"] or {}).get(f) for f in features},
            "return": m["return"],
        }
        for m in members
    ]
    when = "now" if iteration is None else f"after iteration {iteration}"
    console.print(rows_table(f"pool of run {run_id} {when} (features: normalised costs)", rows))


@app.command()
def sql(
    query: str,
    output: Annotated[str, typer.Option("--format", help="table | csv | json")] = "table",
    db: DbOption = None,
) -> None:
    """Read-only SQL over the database; statements that write are refused."""
    if output not in ("table", "csv", "json"):
        fail(f"--format must be table, csv or json, not {output!r}")
    with user_errors():
        existing_engine(db)
        engine = make_readonly_engine(db)
    try:
        with engine.connect() as conn:
            result = conn.execute(text(query))
            columns = list(result.keys())
            rows = [dict(zip(columns, row, strict=True)) for row in result]
    except exc.OperationalError as err:
        message = str(err.orig)
        if "readonly" in message.replace(" ", "").lower() or "query_only" in message.lower():
            fail(f"refused: `sql` is read-only ({message})")
        fail(f"SQL error: {message}")
    except exc.SQLAlchemyError as err:
        if "read-only" in str(err).lower():
            fail(f"refused: `sql` is read-only ({getattr(err, 'orig', err)})")
        fail(f"SQL error: {getattr(err, 'orig', err)}")
    if output == "json":
        typer.echo(json.dumps(rows, indent=2, default=str))
    elif output == "csv":
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)
        typer.echo(buffer.getvalue(), nl=False)
    else:
        console.print(rows_table(f"{len(rows)} row(s)", rows))


@app.command()
def train(
    weights: Annotated[
        str, typer.Option("--weights", help="Reward weights, e.g. torque=-1,fall=0 (others 1).")
    ] = "",
    algo: Annotated[str, typer.Option("--algo", help="ppo | td3 | sac")] = "ppo",
    env_id: Annotated[
        str, typer.Option("--env", help="A gymnasium env with a components adapter.")
    ] = "BipedalWalker-v3",
    timesteps: Annotated[int, typer.Option("--timesteps", min=1)] = 300_000,
    seed: Annotated[int, typer.Option("--seed", min=0)] = 0,
    episodes: Annotated[int, typer.Option("--episodes", min=1, help="Evaluation episodes.")] = 10,
    hyperparams: Annotated[
        str, typer.Option("--hyperparams", help="Overrides as JSON, e.g. '{\"n_envs\": 8}'.")
    ] = "{}",
    db: DbOption = None,
    storage: StorageOption = None,
) -> None:
    """One training under given weights (the proposal's reward-function figures), stored as a
    model that `render` can show."""
    from orchestrator.standalone import train_and_store
    from workers.training import TrainSpec

    with user_errors():
        try:
            pairs = (p.split("=", 1) for p in weights.split(",") if p.strip())
            parsed = {k.strip(): float(v) for k, v in pairs}
        except ValueError:
            fail(f"--weights expects name=number pairs separated by commas, got {weights!r}")
        try:
            overrides = json.loads(hyperparams)
        except json.JSONDecodeError as err:
            fail(f"--hyperparams is not JSON: {err}")
        try:
            spec = TrainSpec(
                env_id=env_id,
                weights=parsed,
                seed=seed,
                timesteps=timesteps,
                algo=algo,
                hyperparams=overrides,
            )
        except ValueError as err:
            fail(str(err))
        engine = writable_engine(db)
        summary = train_and_store(
            engine, spec, episodes=episodes, storage=storage, progress=_bar(timesteps)
        )
    console.print(
        per_feature_table(
            f"model {summary['model']}: mean over {episodes} episodes "
            "(raw costs, lower is better); "
            f"return {summary['return']:.1f}",
            {"cost": summary["costs"]},
            summary["costs"],
        )
    )


def _bar(total: int) -> Callable[[int, int], None]:
    from rich.progress import Progress

    progress = Progress(console=console, transient=True)
    task = progress.add_task("training", total=total)
    progress.start()

    def report(done: int, total_: int) -> None:
        progress.update(task, completed=done, total=total_)
        if done >= total_:
            progress.stop()

    return report


@app.command()
def plot(
    run_id: int,
    output: Annotated[Path, typer.Option("-o", "--output", help="PNG file to write.")],
    db: DbOption = None,
) -> None:
    """Features and return per iteration (seeds as bands, novices as dotted lines) and gamma."""
    from cli.plots import plot_run
    from orchestrator.reports import candidate_features, pool_at, run_status

    with user_errors():
        engine = existing_engine(db)
        with session_scope(engine) as session:
            status_ = run_status(session, run_id)
            candidates = candidate_features(session, run_id)
            reference = pool_at(session, run_id, -1)
    try:
        plot_run(status_, candidates, output, reference=reference)
    except ValueError as err:
        fail(str(err))
    console.print(f"wrote {output}")


@app.command()
def render(
    model_id: int,
    output: Annotated[Path, typer.Option("-o", "--output", help="GIF file to write.")],
    seed: Annotated[int, typer.Option("--seed")] = 0,
    max_steps: Annotated[int | None, typer.Option("--max-steps", min=1)] = None,
    db: DbOption = None,
) -> None:
    """A GIF of a stored model's rollout."""
    from orchestrator.standalone import render_model

    with user_errors():
        engine = existing_engine(db)
        try:
            frames = render_model(engine, model_id, output, seed=seed, max_steps=max_steps)
        except LookupError as err:
            fail(str(err))
    console.print(f"wrote {output} ({frames} frames)")


@app.command()
def sweep(
    file: Annotated[Path, typer.Argument(help="A sweep file (TOML, see orchestrator/sweep.py).")],
    address: AddressOption = None,
    db: DbOption = None,
    storage: StorageOption = None,
) -> None:
    """A grid of experiments on Ray Tune, each trial one run in the same database; running the
    same file again resumes it. Prints a summary table at the end."""
    from orchestrator.artifacts import storage_root
    from orchestrator.dispatcher import check_address
    from orchestrator.sweep import load_sweep, run_sweep

    with user_errors():
        spec, points = load_sweep(file)
        if address:
            check_address(address)
        writable_engine(db)
    console.print(f"sweep {spec.name}: {len(points)} point(s), {spec.concurrent} at once")
    rows = run_sweep(
        spec, points, db=resolve_url(db), storage=storage_root(storage), address=address
    )
    console.print(rows_table(f"sweep {spec.name}", rows))
    if any(str(r["state"]) != "done" for r in rows):
        fail("some points did not finish; run the same command again to resume them", code=1)


@config_app.command("show")
def config_show(
    config: Annotated[Path | None, typer.Option("--config", help="A TOML config file.")] = None,
    preset: Annotated[str | None, typer.Option("--preset")] = None,
    set_: Annotated[list[str] | None, typer.Option("--set", help="key=value overrides.")] = None,
) -> None:
    """Print the effective config (preset, then file, then --set) as TOML."""
    with user_errors():
        experiment = load_config(preset, config, set_ or [])
        typer.echo(config_to_toml(experiment, preset=base_preset(preset, config)))


@config_app.command("validate")
def config_validate(
    config: Annotated[Path, typer.Argument(help="A TOML config file.")],
    preset: Annotated[str | None, typer.Option("--preset")] = None,
) -> None:
    """Check a config file; exit 0 if it can be run, 2 with the reason otherwise."""
    with user_errors():
        experiment = load_config(preset, config, [])
    console.print(f"{config}: ok ({experiment.env_id}, {experiment.iterations} iterations)")


@db_app.command("upgrade")
def db_upgrade(db: DbOption = None) -> None:
    """Bring a database written by an older minsub-orch to this version's schema (additive
    Alembic migrations, one transaction; launch and resume do it on their own)."""
    with user_errors():
        engine = open_existing(db)
        before = check_schema(engine, allow_empty=False)
        upgrade(engine)
        after = check_schema(engine)
    console.print(f"schema {before} -> {after}" if before != after else f"schema {after}: current")


def main() -> None:
    try:
        app()
    except BrokenPipeError:  # `minsub-orch sql ... | head`
        sys.stderr.close()

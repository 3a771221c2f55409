"""Commands that read stored runs and write nothing: `status`, `pool`, `sql` and `plot`."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from cli.common import DbOption, fail, user_errors, write_errors
from cli.console import console, fmt
from cli.output import FormatOption, OutputFormat, json_text, print_rows, print_table

if TYPE_CHECKING:  # the summaries load SQLAlchemy's models: only when a command reads a run
    from orchestrator.summaries import RunStatus

# SQLAlchemy and the models are imported by each command, not here: `cli.app` imports this
# module for every command, `config show` and `--help` included.


def status(
    run_id: Annotated[int | None, typer.Argument(help="A run; all runs when left out.")] = None,
    output: FormatOption = OutputFormat.TABLE,
    as_json: Annotated[bool, typer.Option("--json", help="Same as --format json.")] = False,
    db: DbOption = None,
) -> None:
    """Runs, or one run: iterations, w, alpha, support-vector counts, gamma, job states.

    `--format json` prints the whole object (the run and its iterations); `--format csv` one row
    per run, or one per iteration of the run."""
    from db.engine import session_scope
    from db.open import open_existing
    from orchestrator.summaries import run_status, runs_overview

    if as_json:
        if output not in (OutputFormat.TABLE, OutputFormat.JSON):
            fail(f"--json is --format json: it cannot be combined with --format {output}")
        output = OutputFormat.JSON
    with user_errors():
        engine = open_existing(db)
        with session_scope(engine) as session:
            if run_id is None:
                overview = runs_overview(session)
            else:
                status = run_status(session, run_id)
    if run_id is None:
        if output == OutputFormat.JSON:
            typer.echo(json_text(overview))
        else:
            print_rows(overview, output, title="runs")
    elif output == OutputFormat.JSON:
        typer.echo(json_text(status))
    elif output == OutputFormat.CSV:
        print_rows(status["iterations"], output)
    else:
        _print_run(status)


def _print_run(data: RunStatus) -> None:
    """One run's `status` as a header, its job counts and its iteration table."""
    from orchestrator.summaries import result_text

    # A run whose pool still trains has no best model: say so, not "best model None".
    best = "no best model" if data["best_model"] is None else f"best model {data['best_model']}"
    console.print(
        f"run [bold]{data['id']}[/] {data['name'] or ''}  state [bold]{data['state']}[/]  "
        f"env {data['env_id']}  seed {data['seed']}  {best}"
    )
    if data["message"]:
        console.print(f"[red]{data['message']}[/]")
    reused = (
        f" ({data['reused_jobs']} reused from earlier trainings)" if data["reused_jobs"] else ""
    )
    console.print(
        "jobs: " + ", ".join(f"{k} {v}" for k, v in sorted(data["jobs"].items())) + reused
    )
    console.print(
        "sel.: on the selection episodes that chose the learner (episodes (sel.): how many per "
        "candidate; confident: every margin at the selection confidence, ALGORITHM.md 7.2); "
        "held-out: on report episodes no decision reads (7.1). Per feature: w_t / alpha_t / "
        "|SV_k|"
    )
    print_table("iterations", _iteration_rows(data))
    for env_id in data.get("extra_eval_envs", []):
        print_table(f"on extra evaluation env {env_id}", _extra_env_rows(data, env_id))
    if data["result"]:
        console.print(result_text(data["result"]))


def _iteration_rows(data: RunStatus) -> list[dict[str, Any]]:
    rows = []
    sequential = any(it["confident_gamma"] is not None for it in data["iterations"])
    for it in data["iterations"]:
        row = {
            "t": it["index"],
            "state": it["state"],
            "gamma (sel.)": it["gamma"],
            **({"gamma (sel., confident)": it["confident_gamma"]} if sequential else {}),
            "gamma (held-out)": it["report_gamma"],
            "episodes (sel.)": _episodes_used(it["selection_episodes"]),
            "J": it["subdominance"],
            "return (sel.)": it["chosen_return"],
            "return (held-out)": it["report_return_mean"],
            "chosen": it["chosen_model"],
        }
        for f in data["features"]:
            count = (it["support_counts"] or {}).get(f, "-")
            row[f] = f"{fmt(it['weights'][f])} / {fmt(it['alphas'][f])} / {count}"
        rows.append(row)
    return rows


def _episodes_used(per_slot: dict[str, int] | None) -> str:
    """The selection episodes the learner choice read, per candidate slot: `12/12/3`."""
    if not per_slot:
        return "-"
    return "/".join(str(per_slot[slot]) for slot in sorted(per_slot, key=int))


def _extra_env_rows(data: RunStatus, env_id: str) -> list[dict[str, Any]]:
    """`status RUN`'s table of one extra env: each iteration's chosen learner, R's members and
    the result, with the episodes their figures are over (sel.: selection; held-out: report)."""
    models = [
        (f"iteration {it['index']}", it["chosen_model"], it["extra_envs"])
        for it in data["iterations"]
    ]
    models += [(f"R: {m['name']}", m["model"], m["extra_envs"]) for m in data["pool"]]
    if data["result"]:
        models.append(("result", data["result"]["model"], data["result"]["extra_envs"]))
    on = {"selection": "sel.", "report": "held-out", None: ""}
    rows = []
    for who, model, envs in models:
        if envs is None:  # an iteration not updated yet, a novice not trained yet
            continue
        figures = envs[env_id]
        rows.append(
            {
                "model of": who,
                "model": model,
                "episodes": f"{figures['episodes']} {on[figures['purpose']]}".strip(),
                "return": figures["return_mean"],
                "fall rate": figures["fall_rate"],
            }
        )
    return rows


def pool(
    run_id: int,
    iteration: Annotated[
        int | None, typer.Option("--iteration", help="After iteration T (-1: the initial pool).")
    ] = None,
    output: FormatOption = OutputFormat.TABLE,
    db: DbOption = None,
) -> None:
    """The working pool (demonstrations D) as it stood after iteration T."""
    from db.engine import session_scope
    from db.open import open_existing
    from db.repository import get_run
    from orchestrator.summaries import pool_at

    with user_errors():
        engine = open_existing(db)
        with session_scope(engine) as session:
            members = pool_at(session, run_id, iteration)
            features = list(get_run(session, run_id).features)
    rows = [
        {
            "rank": m["rank"],
            "model": m["model"],
            "kind": m["kind"],
            "name": m["name"],
            "origin": m["origin"],
            "joined": m["joined"],
            **{f: (m["features"] or {}).get(f) for f in features},
            "return": m["return"],
            "source": m["source"],
            "hash": m["hash"][:12] if output == OutputFormat.TABLE else m["hash"],
        }
        for m in members
    ]
    when = "now" if iteration is None else f"after iteration {iteration}"
    title = f"pool of run {run_id} {when} (features: normalised costs)"
    print_rows(rows, output, title=title)


def sql(
    query: str,
    output: FormatOption = OutputFormat.TABLE,
    db: DbOption = None,
) -> None:
    """Read-only SQL over the database; statements that write are refused.

    JSON columns (weights, alphas, features, ...) print as JSON values with `--format json` and
    as JSON text in a `--format csv` cell, the same on SQLite and PostgreSQL."""
    from sqlalchemy import exc, text

    from db.engine import make_readonly_engine
    from db.open import open_existing

    if not query.strip().strip(";").strip():
        fail("nothing to run: the query is empty")
    with user_errors():
        open_existing(db)  # only to refuse a missing database or an unknown schema
        engine = make_readonly_engine(db, decode_json=True)
    try:
        with engine.connect() as conn:
            result = conn.execute(text(query))
            if not result.returns_rows:  # a comment alone, BEGIN, a pragma that sets nothing
                fail("nothing to show: the statement returns no rows (`sql` runs queries)")
            columns = list(result.keys())
            rows = [dict(zip(columns, row, strict=True)) for row in result]
    except exc.SQLAlchemyError as err:
        message = str(getattr(err, "orig", None) or err)
        said = message.lower()
        # SQLite's mode=ro and query_only, PostgreSQL's read-only transaction
        if any(word in said.replace(" ", "") for word in ("readonly", "query_only", "read-only")):
            fail(f"refused: `sql` is read-only ({message})")
        if "not authorized" in said or "authorization denied" in said:  # db.engine's authorizer
            fail(
                "refused: `sql` is read-only: it opens no other database file (ATTACH, VACUUM) "
                "and sets no pragma"
            )
        fail(f"SQL error: {message}")
    print_rows(rows, output, title=f"{len(rows)} row(s)", columns=columns)


def plot(
    run_id: int,
    output: Annotated[
        Path,
        typer.Option(
            "-o", "--output", help="Image file to write, in its suffix's format (.png, .svg...)."
        ),
    ],
    pareto: Annotated[
        bool,
        typer.Option(
            "--pareto",
            help="Instead: each iteration's learner against R on every pair of features "
            "(normalised costs; shaded: where a learner beats every member of R on both).",
        ),
    ] = False,
    db: DbOption = None,
) -> None:
    """Features and return per iteration (seeds as bands, novices as dotted lines), the return
    on each extra evaluation env, and gamma; or with `--pareto` the learners against R."""
    from cli.plots import figure_format, pareto_figure, save_figure, stored_run_figure
    from db.engine import session_scope
    from db.open import open_existing
    from orchestrator.summaries import pareto_points

    try:
        figure_format(output)  # before the run is read and drawn
    except ValueError as err:
        fail(str(err))
    with user_errors():
        engine = open_existing(db)
        with session_scope(engine) as session:
            try:
                if pareto:
                    figure = pareto_figure(pareto_points(session, run_id))
                else:
                    figure = stored_run_figure(session, run_id)
            except ValueError as err:
                fail(str(err))
    with write_errors():
        save_figure(figure, output)
    console.print(f"wrote {output}")

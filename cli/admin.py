"""The `config` and `db` command groups: show or check a config, upgrade a database."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from cli.common import DbOption, PresetOption, user_errors
from cli.console import console

config_app = typer.Typer(help="Show or check a config.", no_args_is_help=True)
db_app = typer.Typer(help="The database itself.", no_args_is_help=True)


@config_app.command("show")
def config_show(
    config: Annotated[Path | None, typer.Option("--config", help="A TOML config file.")] = None,
    preset: PresetOption = None,
    set_: Annotated[list[str] | None, typer.Option("--set", help="key=value overrides.")] = None,
) -> None:
    """Print the effective config (preset, then file, then --set) as TOML."""
    from orchestrator.config import config_to_toml
    from orchestrator.loading import load_config, parse_sets

    with user_errors():
        experiment, based_on = load_config(
            preset=preset, file=config, overrides=parse_sets(set_ or [])
        )
        typer.echo(config_to_toml(experiment, preset=based_on))


@config_app.command("validate")
def config_validate(
    config: Annotated[Path, typer.Argument(help="A TOML config file.")],
    preset: PresetOption = None,
    set_: Annotated[
        list[str] | None,
        typer.Option("--set", help="Override a config field: key=value (repeatable), as launch."),
    ] = None,
) -> None:
    """Check a config file (with the overrides `launch` would get); exit 0 if it can be run, 2
    with the reason otherwise."""
    from orchestrator.loading import load_config, parse_sets

    with user_errors():
        experiment, _ = load_config(preset=preset, file=config, overrides=parse_sets(set_ or []))
    console.print(f"{config}: ok ({experiment.env_id}, {experiment.iterations} iterations)")


@db_app.command("upgrade")
def db_upgrade(db: DbOption = None) -> None:
    """Bring a database written by an older minsub-orch to this version's schema (Alembic
    migrations, one transaction; launch and resume do it on their own)."""
    from db.open import upgrade_existing

    with user_errors():
        before, after = upgrade_existing(db)
    console.print(f"schema {before} -> {after}" if before != after else f"schema {after}: current")


@db_app.command("export")
def db_export(
    output: Annotated[Path, typer.Argument(help="The SQLite file to write (must not exist).")],
    db: DbOption = None,
) -> None:
    """Copy the database into one portable SQLite file (`db/export.py`): every run, job, model,
    episode, iteration, pool event and support set, with the views of docs/SQL.md; no run locks,
    and no model artifacts (those are files under the storage folder, never in the database).
    A database of an older schema is copied as it is and the copy upgraded; the source is never
    written. Query the copy with `minsub-orch sql --db OUTPUT`."""
    from db.export import export_database
    from db.open import open_as_it_is

    with user_errors():
        summary = export_database(open_as_it_is(db), output)
    rows = sum(summary.rows.values())
    console.print(
        f"{output}: {rows:,} rows in {len(summary.rows)} tables, "
        f"{summary.size_bytes / 1e6:.1f} MB (no model artifacts)"
    )

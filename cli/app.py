"""The `minsub-orch` command line: the one Typer app, with each group's commands registered on it.

The commands live by group (`cli.runs`, `cli.reading`, `cli.models`, `cli.admin`); they parse,
call orchestrator and db, and render with rich. Bad input (a config that does not validate, an
unknown environment or feature, a database of an unknown schema, a run that does not exist, an
unreachable cluster) gets one clear line on stderr and exit code 2, before anything is written.
"""

from __future__ import annotations

import sys
from typing import Annotated

import typer

from cli import admin, models, reading, runs

app = typer.Typer(
    help="MinSub IOC on Ray: superhuman RL from novice demonstrations, state in SQL.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode="markdown",
)


def version_text() -> str:
    """`minsub-orch VERSION`, the installed package's version (importlib.metadata)."""
    from importlib import metadata

    try:
        return f"minsub-orch {metadata.version('minsub-orch')}"
    except metadata.PackageNotFoundError:  # run from a checkout that was never installed
        return "minsub-orch (not installed)"


def _print_version(value: bool) -> None:
    if value:
        typer.echo(version_text())
        raise typer.Exit()


@app.callback()
def _options(
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_print_version, is_eager=True, help="Print the version and exit."
        ),
    ] = False,
) -> None:
    """MinSub IOC on Ray: superhuman RL from novice demonstrations, state in SQL."""


# Registration order is the order of `--help`.
app.command()(runs.launch)
app.command()(runs.resume)
app.command()(reading.status)
app.command()(reading.pool)
app.command()(reading.sql)
app.command()(models.train)
app.command()(reading.plot)
app.command()(models.render)
app.command()(models.export)
app.command()(models.clone)
app.command()(runs.sweep)
app.add_typer(admin.config_app, name="config")
app.add_typer(admin.db_app, name="db")


def main() -> None:
    """The `minsub-orch` entry point."""
    # Before any command loads torch: what launch, resume, train, render and export compute is
    # the same on every x86-64 CPU (workers.numerics; a light import, no torch).
    from workers.numerics import pin

    pin()
    try:
        app()
    except BrokenPipeError:  # `minsub-orch sql ... | head`
        sys.stderr.close()

"""What the reading commands print: one `--format table | json | csv` switch, tables that stay
readable off a terminal, the environment variables in `--help`, `--version`, and `launch`'s
first line for scripts."""

from __future__ import annotations

import csv
import io
import json
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest
from rich.console import Console
from typer.testing import CliRunner

from cli.app import app
from cli.console import console
from tests.support import drive_inline, tiny_config

runner = CliRunner()
REPO = Path(__file__).resolve().parent.parent.parent


@pytest.fixture(scope="module")
def finished_db(tmp_path_factory: pytest.TempPathFactory) -> str:
    """The path of a SQLite database holding one finished tiny run (driven in-process)."""
    folder = tmp_path_factory.mktemp("formats")
    db = folder / "minsub.db"
    assert drive_inline(f"sqlite:///{db}", tiny_config(iterations=2), folder / "runs") == (
        1,
        "done",
    )
    return str(db)


def read(*args: str) -> str:
    """Standard output of a command that must succeed."""
    result = runner.invoke(app, list(args))
    assert result.exit_code == 0, result.output
    return result.stdout


def piped(*args: str) -> str:
    """Standard output of `python -m cli ARGS` with a pipe for its output, as `| less` sees it."""
    done = subprocess.run(
        [sys.executable, "-m", "cli", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        check=True,
        env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(REPO)},  # no COLUMNS: rich's default 80
    )
    return done.stdout


# Tables off a terminal ---------------------------------------------------------------------------

WIDE = "SELECT * FROM iteration_summary ORDER BY iteration"


def test_a_wide_sql_result_piped_is_one_line_per_row(finished_db: str) -> None:
    out = piped("sql", WIDE, "--db", finished_db).splitlines()
    columns = piped("sql", WIDE, "--format", "csv", "--db", finished_db).splitlines()[0].split(",")
    assert len(columns) > 20
    # The header with every column name in order, one line per row: no title, data alone.
    assert len(out) == 3, out[:6]
    assert out[0].split() == columns
    assert [line.split()[:2] for line in out[1:]] == [["1", "0"], ["1", "1"]]


def test_a_table_too_wide_for_the_terminal_is_plain_text(
    finished_db: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(Console, "is_terminal", property(lambda self: True))
    monkeypatch.setattr(console, "width", 60)
    narrow = read("sql", WIDE, "--db", finished_db)
    assert "│" not in narrow and len(narrow.splitlines()) == 4
    monkeypatch.setattr(console, "width", 250)
    fits = read("sql", "SELECT iteration, gamma FROM iteration_summary", "--db", finished_db)
    assert "│" in fits and "iteration" in fits  # a rich table where it fits


# One --format for every reading command ----------------------------------------------------------


def test_status_takes_format_and_keeps_json_as_its_alias(finished_db: str) -> None:
    as_json = json.loads(read("status", "1", "--format", "json", "--db", finished_db))
    assert json.loads(read("status", "1", "--json", "--db", finished_db)) == as_json
    assert as_json["state"] == "done" and len(as_json["iterations"]) == 2
    rows = list(
        csv.DictReader(io.StringIO(read("status", "1", "--format", "csv", "--db", finished_db)))
    )
    assert [int(r["index"]) for r in rows] == [0, 1]
    assert json.loads(rows[0]["weights"]) == as_json["iterations"][0]["weights"]  # JSON text
    runs = list(csv.DictReader(io.StringIO(read("status", "--format", "csv", "--db", finished_db))))
    assert [(r["id"], r["state"]) for r in runs] == [("1", "done")]
    assert json.loads(read("status", "--format", "json", "--db", finished_db))[0]["id"] == 1
    refused = runner.invoke(app, ["status", "1", "--json", "--format", "csv", "--db", finished_db])
    assert refused.exit_code == 2 and "--json is --format json" in refused.output


def test_pool_takes_format(finished_db: str) -> None:
    members = json.loads(
        read("pool", "1", "--iteration", "-1", "--format", "json", "--db", finished_db)
    )
    assert [m["rank"] for m in members] == [0, 1, 2]
    rows = list(
        csv.DictReader(
            io.StringIO(
                read("pool", "1", "--iteration", "-1", "--format", "csv", "--db", finished_db)
            )
        )
    )
    assert [int(r["model"]) for r in rows] == [m["model"] for m in members]
    bad = runner.invoke(app, ["pool", "1", "--format", "yaml", "--db", finished_db])
    assert bad.exit_code == 2 and "yaml" in bad.output


def test_launch_prints_the_bare_run_id_first_when_piped(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import cli.runs

    monkeypatch.setattr(cli.runs, "_drive", lambda *args, **kwargs: None)  # no training here
    out = read("launch", "--preset", "smoke", "--db", str(tmp_path / "minsub.db"))
    lines = out.splitlines()
    assert lines[0] == "1" and lines[1].startswith("run id: 1")


# --help and --version ----------------------------------------------------------------------------


def test_help_shows_the_environment_variables() -> None:
    env = {"COLUMNS": "200"}
    launch = runner.invoke(app, ["launch", "--help"], env=env).stdout
    for variable in ("MINSUB_DB", "MINSUB_STORAGE", "RAY_ADDRESS"):
        assert f"env var: {variable}" in launch, variable
    assert "default ./minsub.db" in launch and "./minsub-runs for ./minsub.db" in launch
    for command in (["status"], ["sql"], ["pool"], ["db", "upgrade"]):
        assert "env var: MINSUB_DB" in runner.invoke(app, [*command, "--help"], env=env).stdout


def test_the_database_and_the_storage_come_from_the_environment(
    finished_db: str, tmp_path: Path
) -> None:
    shown = runner.invoke(app, ["status", "--format", "json"], env={"MINSUB_DB": finished_db})
    assert shown.exit_code == 0 and json.loads(shown.stdout)[0]["state"] == "done"
    missing = runner.invoke(app, ["status"], env={"MINSUB_DB": str(tmp_path / "none.db")})
    assert missing.exit_code == 2 and "none.db" in missing.output


def test_version() -> None:
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0
    assert result.stdout == f"minsub-orch {metadata.version('minsub-orch')}\n"

"""What a new user met: each ends in working behaviour, or in one line on stderr and exit code 2
with nothing written. Runs are scripted (no training, no Ray): `launch` and `resume` get a
`ScriptedDispatcher` in place of the `RayDispatcher`."""

from __future__ import annotations

import os
import signal
import sqlite3
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from cli.app import app
from cli.common import RAY_LOST
from cli.console import errors
from db.engine import make_engine
from db.schema import upgrade
from orchestrator.artifacts import default_storage, storage_root
from orchestrator.cluster import RayLostError
from orchestrator.config import config_to_toml
from orchestrator.coordinator import create_run
from tests.orchestrator.scripted import ScriptedDispatcher
from tests.orchestrator.test_tracking import costs, report_costs
from tests.support import drive_inline, final_state, tiny_config

runner = CliRunner()
CONFIG = tiny_config(iterations=2)


def invoke(*args: str, env: dict[str, str] | None = None) -> tuple[int, str, str]:
    """Exit code, standard output and standard error of `minsub-orch ARGS`."""
    result = runner.invoke(app, list(args), env=env)
    return result.exit_code, result.stdout, result.stderr


@pytest.fixture(autouse=True)
def wide_errors() -> None:
    errors.width = 250  # one error line stays one line


@pytest.fixture
def config_file(tmp_path: Path) -> str:
    path = tmp_path / "tiny.toml"
    path.write_text(config_to_toml(CONFIG, preset="smoke"))
    return str(path)


def scripted_ray(monkeypatch: pytest.MonkeyPatch, db: str) -> None:
    """`launch` and `resume` drive their run on scripted episodes, not on Ray."""
    engine = make_engine(db)
    monkeypatch.setattr(
        "orchestrator.dispatcher.RayDispatcher",
        lambda **_: ScriptedDispatcher(engine, costs, report=report_costs),
    )


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> str:
    """A SQLite database holding one finished scripted run of two iterations."""
    folder = tmp_path_factory.mktemp("finished")
    url = f"sqlite:///{folder / 'minsub.db'}"
    dispatcher = ScriptedDispatcher(make_engine(url), costs, report=report_costs)
    assert drive_inline(url, CONFIG, folder / "runs", dispatcher) == (1, "done")
    return url


def run_state(db: Path, run_id: int = 1) -> str:
    with sqlite3.connect(db) as conn:
        return str(conn.execute("SELECT state FROM runs WHERE id = ?", (run_id,)).fetchone()[0])


def one_error_line(code: int, err: str, expected: str) -> None:
    assert code == 2, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert err.startswith("error: ") and expected in err, err


# 1. Ctrl-C while Ray starts --------------------------------------------------------------------


def test_ctrl_c_while_ray_starts_says_how_to_resume_and_resume_drives_the_created_run(
    tmp_path: Path, config_file: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    def interrupted(**_: Any) -> None:
        raise KeyboardInterrupt

    db = tmp_path / "minsub.db"
    monkeypatch.setattr("orchestrator.dispatcher.RayDispatcher", interrupted)
    code, _, err = invoke("launch", "--config", config_file, "--db", str(db))
    assert code == 130, err
    assert (
        "interrupted: finished trainings are stored; continue with\n"
        f"  minsub-orch resume 1 --db {db}"
    ) in err
    assert run_state(db) == "created"
    scripted_ray(monkeypatch, str(db))
    code, out, err = invoke("resume", "1", "--db", str(db))
    assert code == 0, out + err
    assert "resuming run 1 (was created)" in out and "run 1 done" in out
    assert run_state(db) == "done"


def test_a_ctrl_c_during_the_start_of_ray_is_held_until_ray_has_started(
    tmp_path: Path, config_file: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Ray interrupted half-way through its start once crashed the interpreter's exit: the
    interrupt waits for the start to return, then stops the launch as any Ctrl-C does."""
    started: list[bool] = []

    def ray_start(**_: Any) -> object:
        os.kill(os.getpid(), signal.SIGINT)  # the user's Ctrl-C, in the middle of the start
        started.append(True)
        return object()

    before = signal.getsignal(signal.SIGINT)
    db = tmp_path / "minsub.db"
    monkeypatch.setattr("orchestrator.dispatcher.RayDispatcher", ray_start)
    code, _, err = invoke("launch", "--config", config_file, "--db", str(db))
    assert code == 130 and started == [True], err
    assert "stopping once Ray has started" in err and "minsub-orch resume 1 --db" in err
    assert signal.getsignal(signal.SIGINT) == before
    assert run_state(db) == "created"


class RayDiesDispatcher(ScriptedDispatcher):
    """Its Ray dies on the wait after the first candidate was submitted (as a killed raylet makes
    every `ray.get` of the run's tasks fail at once)."""

    def wait(self, timeout: float) -> Any:
        if any(s.kind == "candidate" for s in self.submissions):
            raise RayLostError("LocalRayletDiedError: The task's local raylet died.")
        return super().wait(timeout)


def test_a_lost_ray_interrupts_the_run_without_spending_attempts_and_resume_ends_it_alike(
    tmp_path: Path, config_file: str, monkeypatch: pytest.MonkeyPatch, finished: str
) -> None:
    db = tmp_path / "minsub.db"
    engine = make_engine(str(db))
    monkeypatch.setattr(
        "orchestrator.dispatcher.RayDispatcher",
        lambda **_: RayDiesDispatcher(engine, costs, report=report_costs),
    )
    code, _, err = invoke("launch", "--config", config_file, "--db", str(db))
    assert code == RAY_LOST, err
    assert "run 1 interrupted: this machine's Ray stopped (LocalRayletDiedError" in err, err
    assert f"continue with `minsub-orch resume 1 --db {db}`" in err and "Traceback" not in err
    assert run_state(db) == "interrupted"
    with sqlite3.connect(db) as conn:
        open_jobs = conn.execute(
            "SELECT kind, state, attempts, error FROM jobs WHERE state != 'done'"
        ).fetchall()
    assert {(kind, state) for kind, state, _, _ in open_jobs} == {
        ("candidate", "pending"),
        ("pool_report", "pending"),
    }
    candidates = [(n, error) for kind, _, n, error in open_jobs if kind == "candidate"]
    assert candidates and all("this machine's Ray stopped" in (e or "") for _, e in candidates)
    assert all(n <= 1 for n, _ in candidates)  # the one attempt that was running, no failure
    scripted_ray(monkeypatch, str(db))
    code, out, err = invoke("resume", "1", "--db", str(db))
    assert code == 0, out + err
    assert final_state(f"sqlite:///{db}", 1) == final_state(finished, 1)


# 2. --db naming a file that is not a database --------------------------------------------------

COMMANDS_THAT_OPEN_A_DATABASE = [
    ["status"],
    ["status", "1"],
    ["pool", "1"],
    ["sql", "SELECT 1"],
    ["plot", "1", "-o", "run.png"],
    ["launch", "--preset", "smoke"],
    ["resume", "1"],
    ["render", "1", "-o", "run.gif"],
    ["export", "1", "-o", "exported"],
    ["db", "upgrade"],
    ["db", "export", "copy.db"],
]


@pytest.mark.parametrize("text", ["a config, not a database\n", '{"runs": [1, 2]}\n'])
@pytest.mark.parametrize("command", COMMANDS_THAT_OPEN_A_DATABASE, ids=" ".join)
def test_a_file_that_is_not_a_database_is_one_line_for_every_command(
    tmp_path: Path, command: list[str], text: str
) -> None:
    not_a_db = tmp_path / "notes.txt"
    not_a_db.write_text(text)
    for args, env in (
        ([*command, "--db", str(not_a_db)], None),
        (command, {"MINSUB_DB": str(not_a_db)}),
    ):
        code, _, err = invoke(*args, env=env)
        one_error_line(code, err, f"{not_a_db} is not a SQLite database")
    assert not_a_db.read_text() == text
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


# 3. plot -o with a suffix matplotlib cannot write, or under a file --------------------------------


@pytest.mark.parametrize("name", ["p.jpgx", "noext"])
def test_plot_to_an_unknown_format_names_the_formats(
    finished: str, tmp_path: Path, name: str
) -> None:
    code, _, err = invoke("plot", "1", "-o", str(tmp_path / name), "--db", finished)
    one_error_line(code, err, "the figure is written as one of")
    assert ".png" in err and ".svg" in err
    assert list(tmp_path.iterdir()) == []


def test_plot_under_a_file_says_that_it_is_a_file(finished: str, tmp_path: Path) -> None:
    afile = tmp_path / "afile.txt"
    afile.write_text("notes")
    code, _, err = invoke("plot", "1", "-o", str(afile / "p.png"), "--db", finished)
    one_error_line(code, err, f"cannot write {afile / 'p.png'}: {afile} is a file, not a folder")
    assert [p.name for p in tmp_path.iterdir()] == ["afile.txt"]


def test_plot_puts_iteration_ticks_on_whole_iterations(finished: str) -> None:
    from cli.plots import stored_run_figure
    from db.engine import session_scope

    with session_scope(make_engine(finished)) as session:
        figure = stored_run_figure(session, 1)
    for ax in figure.axes:
        ticks = [t for t in ax.get_xticks() if ax.get_xlim()[0] <= t <= ax.get_xlim()[1]]
        assert ticks and all(float(t).is_integer() for t in ticks), (ax.get_title(), ticks)


# 4. Each database its own artifact folder ---------------------------------------------------------


def test_two_databases_in_one_folder_keep_their_artifacts_apart(
    tmp_path: Path, config_file: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    for name in ("mine", "theirs"):
        db = f"{name}.db"  # relative, as a user types it, in the working directory (tmp_path)
        scripted_ray(monkeypatch, db)
        code, out, err = invoke("launch", "--config", config_file, "--db", db)
        assert code == 0 and "run 1 done" in out, out + err
    assert not (tmp_path / "minsub-runs").exists()
    for name in ("mine", "theirs"):
        folder = tmp_path / f"{name}-runs" / "run-1"
        assert (folder / "run.log").read_text().count("driving from state") == 1
        with sqlite3.connect(tmp_path / f"{name}.db") as conn:
            paths = [Path(p) for (p,) in conn.execute("SELECT artifact_path FROM models")]
        assert paths and all(p.parent == folder / "models" for p in paths)


def test_the_default_storage_is_the_databases_own(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("MINSUB_STORAGE", raising=False)
    monkeypatch.delenv("MINSUB_DB", raising=False)
    assert default_storage(None) == tmp_path / "minsub-runs"  # the default ./minsub.db
    assert default_storage("sub/results.db") == tmp_path / "sub" / "results-runs"
    assert default_storage(f"sqlite:///{tmp_path}/x.sqlite3") == tmp_path / "x-runs"
    assert default_storage("postgresql://me@db.lab:5433/exp") == Path("db.lab-5433-exp-runs")
    assert default_storage("postgresql://me@db.lab/other") == Path("db.lab-other-runs")
    monkeypatch.setenv("MINSUB_DB", "env.db")
    assert storage_root(None) == tmp_path / "env-runs"
    assert storage_root("given", db="mine.db") == Path("given")  # --storage wins
    monkeypatch.setenv("MINSUB_STORAGE", "shared")
    assert storage_root(None, db="mine.db") == Path("shared")


# 5. `sql` writes no file -------------------------------------------------------------------------


@pytest.mark.parametrize(
    "statement",
    [
        "ATTACH DATABASE 'evil.db' AS e",
        "VACUUM INTO 'evil.db'",
        "PRAGMA query_only = OFF",
        "PRAGMA user_version = 7",
        "PRAGMA journal_mode = DELETE",
    ],
)
def test_sql_refuses_what_would_write_a_file(finished: str, tmp_path: Path, statement: str) -> None:
    code, _, err = invoke("sql", statement, "--db", finished)
    one_error_line(code, err, "refused: `sql` is read-only")
    assert not (tmp_path / "evil.db").exists() and list(tmp_path.iterdir()) == []
    code, out, _ = invoke("sql", "PRAGMA table_info(runs)", "--db", finished)
    assert code == 0 and "best_model_id" in out


@pytest.mark.parametrize("query", ["", "  ", " ; "])
def test_an_empty_sql_query_is_one_line(finished: str, query: str) -> None:
    code, _, err = invoke("sql", query, "--db", finished)
    one_error_line(code, err, "nothing to run: the query is empty")


# 6. `pool --iteration` of an iteration the run does not have --------------------------------------


@pytest.mark.parametrize("iteration", ["99", "2", "-2"])
def test_pool_of_an_iteration_the_run_does_not_have(finished: str, iteration: str) -> None:
    code, _, err = invoke("pool", "1", "--iteration", iteration, "--db", finished)
    one_error_line(code, err, f"run 1 has no iteration {iteration}: it has iterations 0 to 1")


# 8. What is printed ------------------------------------------------------------------------------


def test_status_of_a_run_whose_pool_trains_says_no_best_model(tmp_path: Path) -> None:
    db = tmp_path / "minsub.db"
    engine = make_engine(str(db))
    upgrade(engine)
    create_run(engine, CONFIG, storage_root=tmp_path / "runs")
    code, out, err = invoke("status", "1", "--db", str(db))
    assert code == 0, err
    assert "None" not in out and "no best model" in out


READERS: list[tuple[list[str], Callable[[str], bool]]] = [
    (["status"], lambda header: header.split()[:3] == ["id", "name", "state"]),
    (["pool", "1"], lambda header: header.split()[:2] == ["rank", "model"]),
    (["sql", "SELECT id, state FROM runs"], lambda header: header.split() == ["id", "state"]),
]


@pytest.mark.parametrize(
    ("command", "is_header"), READERS, ids=[" ".join(command) for command, _ in READERS]
)
def test_piped_tables_are_the_data_alone(
    finished: str, command: list[str], is_header: Callable[[str], bool]
) -> None:
    """Not a terminal (CliRunner's output is not): a header line, then one line per row."""
    code, out, err = invoke(*command, "--db", finished)
    assert code == 0, err
    lines = out.splitlines()
    assert is_header(lines[0]) and len(lines) > 1, lines
    assert "row(s)" not in out and "pool of run" not in out


def test_launch_into_a_file_draws_its_tables_in_ascii(
    tmp_path: Path, config_file: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    db = str(tmp_path / "minsub.db")
    scripted_ray(monkeypatch, db)
    code, out, err = invoke("launch", "--config", config_file, "--db", db)
    assert code == 0 and "iteration 1" in out, out + err
    assert "w_t+1" in out and "+--" in out  # rich's ASCII box
    assert not set(out) & set("│┃━─┏┗╇╈┡"), out

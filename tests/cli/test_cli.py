"""The command line, driven with typer's CliRunner (and once as the installed program)."""

from __future__ import annotations

import json
import os
import shutil
import socket
import sqlite3
import subprocess
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli.app import app
from cli.console import console, errors, fmt
from orchestrator.config import config_to_toml
from tests.support import copy_sqlite, drive_inline, free_port, tiny_config

runner = CliRunner()


@pytest.fixture(autouse=True)
def wide_console() -> None:
    """Tables are checked for their text, not for how an 80-column terminal wraps it."""
    console.width = 250
    errors.width = 250


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory: pytest.TempPathFactory) -> str:
    """A database holding one finished tiny run (driven in-process, no Ray)."""
    folder = tmp_path_factory.mktemp("finished")
    url = f"sqlite:///{folder / 'minsub.db'}"
    assert drive_inline(url, tiny_config(iterations=2), folder / "runs") == (1, "done")
    return url


def invoke(*args: str) -> tuple[int, str]:
    result = runner.invoke(app, list(args))
    return result.exit_code, result.output + (result.stderr if result.stderr_bytes else "")


# Reading a run ---------------------------------------------------------------------------------


def test_status_lists_runs_and_details_one(finished_run: str) -> None:
    code, out = invoke("status", "--db", finished_run)
    assert code == 0 and "done" in out and "2/2" in out
    code, out = invoke("status", "1", "--db", finished_run)
    assert code == 0 and "iterations" in out and "gamma" in out


def test_status_json_has_the_documented_shape(finished_run: str) -> None:
    code, out = invoke("status", "1", "--json", "--db", finished_run)
    assert code == 0
    data = json.loads(out)
    assert data["state"] == "done"
    assert [it["index"] for it in data["iterations"]] == [0, 1]
    features = {"time", "effort", "precision"}
    for it in data["iterations"]:
        for key in ("weights", "alphas", "support_counts", "learner_features"):
            assert set(it[key]) == features, key
        assert 0.0 <= it["gamma"] <= 1.0
        assert isinstance(it["chosen_model"], int)


def test_pool_shows_the_working_set_after_an_iteration(finished_run: str) -> None:
    code, initial = invoke("pool", "1", "--iteration", "-1", "--db", finished_run)
    assert code == 0 and "novice 'default'" in initial and "chosen learner" not in initial
    code, later = invoke("pool", "1", "--iteration", "1", "--db", finished_run)
    assert code == 0 and "chosen learner of iteration" in later


@pytest.mark.parametrize("fmt", ["table", "csv", "json"])
def test_sql_reads_the_views_in_every_format(finished_run: str, fmt: str) -> None:
    code, out = invoke(
        "sql",
        "SELECT iteration, gamma FROM iteration_summary ORDER BY iteration",
        "--format",
        fmt,
        "--db",
        finished_run,
    )
    assert code == 0, out
    if fmt == "json":
        assert [row["iteration"] for row in json.loads(out)] == [0, 1]
    elif fmt == "csv":
        assert out.splitlines()[0] == "iteration,gamma" and len(out.splitlines()) == 3
    else:  # not a terminal: the data alone
        lines = out.splitlines()
        assert lines[0].split() == ["iteration", "gamma"] and len(lines) == 3


@pytest.mark.parametrize(
    "statement",
    [
        "DELETE FROM runs",
        "UPDATE runs SET state = 'x'",
        "DROP VIEW pool_history",
        "INSERT INTO runs (config) VALUES ('{}')",
        "PRAGMA query_only = OFF; DELETE FROM runs",
    ],
)
def test_sql_refuses_writes(finished_run: str, statement: str) -> None:
    code, out = invoke("sql", statement, "--db", finished_run)
    assert code != 0
    assert "read-only" in out or "SQL error" in out
    with sqlite3.connect(finished_run.removeprefix("sqlite:///")) as conn:
        assert conn.execute("SELECT count(*), min(state) FROM runs").fetchone() == (1, "done")


def test_plot_writes_a_png(finished_run: str, tmp_path: Path) -> None:
    out_file = tmp_path / "run.png"
    code, out = invoke("plot", "1", "-o", str(out_file), "--db", finished_run)
    assert code == 0, out
    assert out_file.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # Under a file, where no folder can be made: one line, exit 2, nothing written.
    code, out = invoke("plot", "1", "-o", str(out_file / "run.png"), "--db", finished_run)
    assert code == 2, out
    assert f"error: cannot write {out_file / 'run.png'}: " in out and "Traceback" not in out
    assert [p.name for p in tmp_path.iterdir()] == ["run.png"]


def test_config_show_round_trips_through_validate(tmp_path: Path) -> None:
    code, shown = invoke("config", "show", "--preset", "smoke", "--set", "iterations=7")
    assert code == 0 and "iterations = 7" in shown
    path = tmp_path / "shown.toml"
    path.write_text(shown)
    code, out = invoke("config", "validate", str(path))
    assert code == 0 and "ok" in out


def test_config_show_nests_dotted_sets_and_names_the_file_preset(tmp_path: Path) -> None:
    path = tmp_path / "smoke.toml"
    path.write_text('preset = "smoke"\niterations = 3\n')
    code, shown = invoke(
        "config", "show", "--config", str(path), "--set", "minsub.lam=0.5", "--set", "name=a b"
    )
    assert code == 0, shown
    assert shown.startswith('preset = "smoke"\n')
    assert 'name = "a b"' in shown and "iterations = 3" in shown
    assert "lam = 0.5" in shown.split("[minsub]")[1]


# Bad input: one clear line, exit code 2, nothing written ----------------------------------------


def _config_file(tmp_path: Path, text: str) -> str:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    return str(path)


BAD_LAUNCHES = {
    "unknown key": (
        ["--config", "{file}"],
        'env_id = "minsub/CursorPointing-v0"\nspeed = 3\n',
        "unknown key",
    ),
    "wrong type": (["--config", "{file}"], 'iterations = "many"\n', "iterations"),
    "negative workers": (["--workers", "-1"], None, "greater than or equal to 1"),
    "negative timesteps": (["--set", "candidate_timesteps=-5"], None, "candidate_timesteps"),
    "unknown env": (["--set", "env_id=NoSuchEnv-v0"], None, "NoSuchEnv-v0"),
    "unknown feature": (["--preset", "smoke", "--set", 'features=["speed"]'], None, "speed"),
    "unknown algorithm": (["--set", "algo=dqn"], None, "algo"),
    "unknown hyperparameter": (
        ["--preset", "smoke", "--set", "hyperparams.bogus_key=1"],
        None,
        "hyperparams: unknown key(s) ['bogus_key']",
    ),
    "bad hyperparameter value": (["--set", "hyperparams.n_envs=0"], None, "n_envs"),
    "negative report episodes": (["--set", "report_episodes=-1"], None, "report_episodes"),
    "no final report episodes": (["--set", "final_report_episodes=0"], None, "final_report"),
    "more report than final episodes": (
        ["--set", "report_episodes=5", "--set", "final_report_episodes=4"],
        None,
        "exceeds final_report_episodes",
    ),
    "missing config file": (["--config", "/no/such/file.toml"], None, "does not exist"),
    "unknown preset": (["--preset", "huge"], None, "unknown preset"),
    "bad --set": (["--set", "iterations"], None, "key=value"),
    "--set of a value and a table": (
        ["--set", "minsub=1", "--set", "minsub.lam=2"],
        None,
        "not a table",
    ),
    "unknown --tracker": (["--tracker", "wandb"], None, "'wandb' is not one of tensorboard"),
    "unknown tracker in the config": (["--set", 'trackers=["wandb"]'], None, "trackers"),
    "nobody at --address": (
        ["--preset", "smoke", "--address", "127.0.0.1:{port}"],
        None,
        "no Ray cluster",
    ),
}


@pytest.mark.parametrize("case", list(BAD_LAUNCHES))
def test_bad_launch_input_exits_2_and_writes_nothing(case: str, tmp_path: Path) -> None:
    args, file_text, expected = BAD_LAUNCHES[case]
    file = _config_file(tmp_path, file_text) if file_text else ""
    args = [a.format(file=file, port=free_port()) for a in args]
    db = tmp_path / "minsub.db"
    code, out = invoke("launch", *args, "--db", str(db), "--storage", str(tmp_path / "runs"))
    assert code == 2, out
    assert expected in out
    assert not db.exists() and not (tmp_path / "runs").exists()


def test_a_bad_hyperparameter_is_one_line_before_anything_is_written(tmp_path: Path) -> None:
    db = tmp_path / "minsub.db"
    bogus = ["--preset", "smoke", "--set", "hyperparams.bogus_key=1"]
    result = runner.invoke(app, ["launch", *bogus, "--db", str(db)])
    assert result.exit_code == 2, result.output
    assert result.stdout == "" and len(result.stderr.splitlines()) == 1, result.output
    assert result.stderr.startswith("error: invalid config: hyperparams: unknown key(s)")
    assert not db.exists()
    # `config validate` takes the same --set as launch, and refuses the same way.
    config = _config_file(tmp_path, 'preset = "smoke"\n')
    code, out = invoke("config", "validate", config, "--set", "hyperparams.bogus_key=1")
    assert code == 2 and "bogus_key" in out, out
    code, out = invoke("config", "validate", config, "--set", "hyperparams.n_epochs=3")
    assert code == 0 and "ok" in out, out


def test_a_database_of_a_newer_schema_is_refused(finished_run: str, tmp_path: Path) -> None:
    copy = copy_sqlite(finished_run.removeprefix("sqlite:///"), tmp_path / "newer.db")
    with sqlite3.connect(copy) as conn:
        conn.execute("UPDATE alembic_version SET version_num = '9999'")
    for args in (["status"], ["launch", "--preset", "smoke"], ["resume", "1"], ["sql", "SELECT 1"]):
        code, out = invoke(*args, "--db", str(copy))
        assert code == 2, (args, out)
        assert "newer version" in out


@pytest.mark.parametrize(
    "command", [["status", "99"], ["resume", "99"], ["pool", "99"], ["plot", "99", "-o", "x.png"]]
)
def test_a_run_that_does_not_exist_exits_2(finished_run: str, command: list[str]) -> None:
    code, out = invoke(*command, "--db", finished_run)
    assert code == 2 and "run 99 does not exist" in out


def test_reading_a_database_that_does_not_exist_exits_2(tmp_path: Path) -> None:
    code, out = invoke("status", "--db", str(tmp_path / "none.db"))
    assert code == 2 and "does not exist" in out
    assert not (tmp_path / "none.db").exists()


@pytest.mark.parametrize("command", [["launch", "--preset", "smoke"], ["status"]])
def test_a_database_server_that_does_not_answer_exits_2(command: list[str]) -> None:
    pytest.importorskip("psycopg")
    code, out = invoke(*command, "--db", "postgresql://nobody@127.0.0.1:1/none")
    assert code == 2, out
    assert "cannot open database postgresql" in out


# The installed program, end to end --------------------------------------------------------------


@pytest.mark.slow
def test_installed_launch_smoke_runs_to_the_end(tmp_path: Path, ray_cluster: str) -> None:
    """On the test process's Ray cluster (`$RAY_ADDRESS`): a launch that starts a Ray of its own
    is `tests/test_docker.py`'s."""
    exe = shutil.which("minsub-orch")
    assert exe, "the console script is installed"
    config = tmp_path / "tiny.toml"
    config.write_text(config_to_toml(tiny_config(iterations=2), preset="smoke"))
    reports = ["--set", "report_episodes=3", "--set", "final_report_episodes=100"]
    done = subprocess.run(
        [exe, "launch", "--preset", "smoke", "--config", str(config), "--workers", "2", *reports],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
        env=os.environ | {"RAY_USAGE_STATS_ENABLED": "0", "RAY_ADDRESS": ray_cluster},
    )
    assert done.returncode == 0, done.stdout + done.stderr
    # Not a terminal: the first line is the bare run id, for scripts; then the same for people.
    assert done.stdout.splitlines()[0] == "1"
    assert done.stdout.splitlines()[1].startswith("run id: 1")
    with sqlite3.connect(tmp_path / "minsub.db") as conn:
        assert conn.execute("SELECT state FROM runs").fetchall() == [("done",)]
        assert conn.execute(
            "SELECT count(*) FROM iterations WHERE state = 'updated'"
        ).fetchone() == (2,)
        assert conn.execute("SELECT count(*) FROM jobs WHERE state != 'done'").fetchone() == (0,)
        hosts = conn.execute("SELECT DISTINCT node_id FROM jobs").fetchall()
        assert all(h[0] for h in hosts)
        assert conn.execute("PRAGMA integrity_check").fetchone() == ("ok",)
        best_model, best_iteration, best_gamma = conn.execute(
            'SELECT r.best_model_id, i."index", i.gamma FROM runs r JOIN iterations i'
            " ON i.run_id = r.id AND i.chosen_model_id = r.best_model_id"
        ).fetchone()
    # The final message names the best learner's iteration and gamma, not only the last gamma
    # (rich wraps it at the terminal's width: compare the words).
    words = " ".join(done.stdout.split())
    best = f"best model {best_model} (iteration {best_iteration}, gamma {fmt(best_gamma)})"
    assert f"{best}, last gamma" in words
    assert list((tmp_path / "minsub-runs" / "run-1" / "models").glob("*.zip"))
    assert (tmp_path / "minsub-runs" / "run-1" / "run.log").read_text()
    # The held-out result, beside the selection figures, in the output and in `status --json`.
    assert "result: model" in words and "100 held-out episodes" in words
    shown = subprocess.run(
        [exe, "status", "1", "--json"], cwd=tmp_path, capture_output=True, text=True, check=True
    )
    status = json.loads(shown.stdout)
    result = status["result"]
    assert result["report_episodes"] == 100 and result["model"] == best_model
    assert set(result) >= {
        "model", "iteration", "selection_gamma", "report_gamma", "report_gamma_exact",
        "report_gamma_strict", "report_episodes", "report_return_mean", "report_return_ci95",
        "report_fall_rate", "report_fall_rate_ci95",
    }  # fmt: skip
    low, high = result["report_return_ci95"]
    assert low <= result["report_return_mean"] <= high
    for it in status["iterations"]:
        assert it["report_episodes"] == 3 and 0 <= it["report_gamma"] <= 1
        assert {"report_gamma_exact", "report_gamma_strict", "report_return_mean"} <= set(it)
    with sqlite3.connect(tmp_path / "minsub.db") as conn:
        shared = conn.execute(
            "SELECT count(*) FROM episodes s JOIN episodes r ON r.seed = s.seed"
            " WHERE s.purpose = 'selection' AND r.purpose = 'report'"
        ).fetchone()
        assert shared == (0,)


def test_ray_address_comes_from_the_environment_too(tmp_path: Path) -> None:
    db = tmp_path / "minsub.db"
    result = runner.invoke(
        app,
        ["launch", "--preset", "smoke", "--db", str(db)],
        env={"RAY_ADDRESS": f"127.0.0.1:{free_port()}"},
    )
    assert result.exit_code == 2 and "no Ray cluster listens at 127.0.0.1" in result.output
    assert not db.exists()


@pytest.mark.parametrize("command", ["launch --preset smoke", "resume 1"])
def test_a_cluster_without_a_token_here_is_refused_before_anything_is_written(
    command: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Ray 2.61 requires a token on every cluster, and would refuse only once the run is written.
    for name in ("RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH", "RAY_AUTH_MODE"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))  # no ~/.ray/auth_token
    db = tmp_path / "minsub.db"
    with socket.socket() as listener:  # something listens: the address is not the problem
        listener.bind(("127.0.0.1", 0))
        listener.listen()
        address = f"127.0.0.1:{listener.getsockname()[1]}"
        result = runner.invoke(app, [*command.split(), "--address", address, "--db", str(db)])
    assert result.exit_code == 2
    assert f"the Ray cluster at {address} needs its token" in result.output
    assert "ray get-auth-token" in result.output
    assert not db.exists()


@pytest.mark.slow
def test_train_stores_a_model_that_render_draws(tmp_path: Path) -> None:
    db = str(tmp_path / "minsub.db")
    code, out = invoke(
        "train",
        "--env",
        "BipedalWalker-v3",
        "--weights",
        "torque=-1,fall=0",
        "--timesteps",
        "64",
        # One short rollout: the zoo's BipedalWalker settings collect 32 x 2,048 steps and take
        # 10 epochs over them however few timesteps are asked for (a minute and a half here).
        "--hyperparams",
        '{"n_envs": 1, "n_steps": 64, "batch_size": 64, "n_epochs": 1}',
        "--episodes",
        "1",
        "--db",
        db,
        "--storage",
        str(tmp_path / "runs"),
    )
    assert code == 0, out
    assert "model 1" in out and "torque" in out
    with sqlite3.connect(db) as conn:
        weights, origin = conn.execute("SELECT weights, origin FROM models WHERE id = 1").fetchone()
        assert origin == "train" and json.loads(weights)["torque"] == -1.0
        assert conn.execute("SELECT count(*) FROM episodes WHERE model_id = 1").fetchone() == (1,)
    gif = tmp_path / "walker.gif"
    code, out = invoke("render", "1", "-o", str(gif), "--max-steps", "20", "--db", db)
    assert code == 0, out
    assert gif.read_bytes()[:6] in (b"GIF87a", b"GIF89a")


def test_an_older_database_is_read_only_after_db_upgrade(tmp_path: Path) -> None:
    from db.engine import make_engine
    from db.schema import head_revision, upgrade

    db = str(tmp_path / "old.db")
    upgrade(make_engine(db), revision="0001")
    code, out = invoke("status", "--db", db)
    assert code == 2 and "older than this minsub-orch's" in out and "minsub-orch db upgrade" in out
    code, out = invoke("db", "upgrade", "--db", db)
    assert code == 0 and f"schema 0001 -> {head_revision()}" in out, out
    code, out = invoke("status", "--db", db)
    assert code == 0, out
    code, out = invoke("db", "upgrade", "--db", db)
    assert code == 0 and "current" in out
    code, out = invoke("db", "upgrade", "--db", str(tmp_path / "missing.db"))
    assert code == 2 and "does not exist" in out
    assert not (tmp_path / "missing.db").exists()


def test_render_draws_a_model_of_the_small_env(finished_run: str, tmp_path: Path) -> None:
    gif = tmp_path / "cursor.gif"
    code, out = invoke("render", "1", "-o", str(gif), "--db", finished_run)
    assert code == 0, out
    assert gif.read_bytes()[:6] in (b"GIF87a", b"GIF89a")


def test_bad_train_input_exits_2(finished_run: str, tmp_path: Path) -> None:
    db = tmp_path / "minsub.db"
    for args, expected in (
        (["--weights", "torque"], "name=number"),
        (["--algo", "dqn"], "algo"),
        (["--weights", "speed=1"], "speed"),
        (["--hyperparams", "{n_envs: 8}"], "--hyperparams"),
        (["--hyperparams", '{"n_envz": 8}'], "n_envz"),
    ):
        # a tiny budget, so that a validation that lets one through fails fast
        code, out = invoke("train", "--timesteps", "10", *args, "--db", str(db))
        assert code == 2 and expected in out, (args, out)
        assert not db.exists()
    code, out = invoke("render", "999", "-o", str(tmp_path / "x.gif"), "--db", finished_run)
    assert code == 2 and "model 999 does not exist" in out

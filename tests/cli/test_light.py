"""The reading commands do not load the training stack (issue 13: `status` took 2.4 s, 1.2 s of it
importing torch, SB3 and Ray; docs/BENCHMARKS.md, "Reading commands").

In a fresh interpreter: import the modules `status`, `pool` and `sql` use (or `cli.app` alone),
then run each command on a finished run, and list what `sys.modules` holds. Robust where a timing
is not. `config show` and `--help` are checked the same way.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support import drive_inline, tiny_config

ROOT = Path(__file__).resolve().parents[2]
TRAINING_STACK = ("torch", "ray", "stable_baselines3", "gymnasium")
ALSO_UNNEEDED = ("alembic", "scipy", "matplotlib", "workers", "mlflow", "tensorboard")
"""Not the training stack, but not needed to read either: the schema check reads the version
table itself (Alembic is for upgrades), no reading command plots or computes intervals, and the
trackers import their packages when a drive starts them."""

READING_MODULES = (
    "cli.app",
    "cli.reading",
    "orchestrator.summaries",
    "db.engine",
    "db.models",
    "db.open",
    "db.repository",
    "db.schema",
    "db.states",
    "db.views",
)

PROBE = """
import json, sys
for name in {modules!r}:
    __import__(name)
imported = sorted(sys.modules)
from cli.app import app
for args in {commands!r}:
    try:
        app(args, standalone_mode=False)
    except SystemExit:
        pass
print(json.dumps({{"on_import": imported, "after_commands": sorted(sys.modules)}}))
"""


@pytest.fixture(scope="module")
def finished_db(tmp_path_factory: pytest.TempPathFactory) -> str:
    folder = tmp_path_factory.mktemp("light")
    db = folder / "minsub.db"
    assert drive_inline(f"sqlite:///{db}", tiny_config(iterations=1), folder / "runs")[1] == "done"
    return str(db)


def loaded_by(
    commands: list[list[str]], modules: tuple[str, ...] = READING_MODULES
) -> dict[str, list[str]]:
    """The modules a fresh interpreter holds after importing `modules` (`on_import`), and after
    running `commands` too (`after_commands`)."""
    done = subprocess.run(
        [sys.executable, "-c", PROBE.format(modules=modules, commands=commands)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
        env=os.environ | {"PYTHONPATH": str(ROOT)},
    )
    loaded: dict[str, list[str]] = json.loads(done.stdout.splitlines()[-1])
    return loaded


def test_reading_commands_import_no_training_stack(finished_db: str) -> None:
    commands = [
        ["status", "--db", finished_db],
        ["status", "1", "--json", "--db", finished_db],
        ["pool", "1", "--db", finished_db],
        ["sql", "SELECT * FROM iteration_summary", "--format", "csv", "--db", finished_db],
    ]
    for stage, modules in loaded_by(commands).items():
        roots = {name.partition(".")[0] for name in modules}
        assert not roots & set(TRAINING_STACK), (stage, sorted(roots & set(TRAINING_STACK)))
        assert not roots & set(ALSO_UNNEEDED), (stage, sorted(roots & set(ALSO_UNNEEDED)))


@pytest.mark.slow  # two plots in a fresh interpreter: 5 s
def test_plot_imports_no_torch_sb3_ray_or_scipy(finished_db: str, tmp_path: Path) -> None:
    """`plot` loads matplotlib, and `--pareto` on held-out episodes the env adapters (gymnasium:
    their rate components make the features), but nothing that trains."""
    commands = [
        ["plot", "1", "-o", str(tmp_path / "run.png"), "--db", finished_db],
        ["plot", "1", "--pareto", "-o", str(tmp_path / "pareto.png"), "--db", finished_db],
    ]
    roots = {name.partition(".")[0] for name in loaded_by(commands)["after_commands"]}
    assert (tmp_path / "pareto.png").exists() and "matplotlib" in roots
    assert not roots & {"torch", "ray", "stable_baselines3", "scipy"}


def roots_after(commands: list[list[str]]) -> set[str]:
    """The top-level packages a fresh interpreter holds once `cli.app` ran `commands`."""
    return {name.partition(".")[0] for name in loaded_by(commands, ("cli.app",))["after_commands"]}


def test_config_show_and_help_import_no_database_nor_learner() -> None:
    """`config show` took 3.5 s: checking the preset's hyperparameters imported SB3 and torch
    (`orchestrator.config.LEARNER_KEYS`), and every command imported SQLAlchemy's ORM with
    `cli.app`. It validates the config (pydantic) and the env's components (gymnasium)."""
    roots = roots_after([["--help"], ["config", "show"], ["config", "show", "--preset", "smoke"]])
    assert "pydantic" in roots and "gymnasium" in roots
    unneeded = {"torch", "ray", "stable_baselines3", "sqlalchemy", *ALSO_UNNEEDED} - {"workers"}
    assert not roots & unneeded, sorted(roots & unneeded)


def test_status_pool_and_sql_import_no_numpy(finished_db: str) -> None:
    """numpy (`db.repository`'s episode tables) is for the readers that read episodes."""
    commands = [
        ["status", "--db", finished_db],
        ["pool", "1", "--db", finished_db],
        ["sql", "SELECT * FROM runs", "--db", finished_db],
    ]
    roots = roots_after(commands)
    unneeded = {"numpy", *TRAINING_STACK, *ALSO_UNNEEDED}
    assert "sqlalchemy" in roots and not roots & unneeded, sorted(roots & unneeded)

"""Every command the README shows is run, in order, in a fresh folder, and must succeed: the first
run's walkthrough here, the commands after it in `tests/test_readme_configuration.py`.

The README's first command (install, then `launch --workers 2` on the 20-minute quick preset) is
what CI's install step and docs/RESULTS.md cover; it is the one command skipped.
"""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

import pytest

README = Path(__file__).resolve().parent.parent / "README.md"
QUICK_LAUNCH = "minsub-orch launch --workers 2"
INSTALL = "pip install -c constraints.txt -e ."
INSTALL_TESTS = "pip install -c constraints.txt -e '.[dev]'"
SETUP = ("printf ",)
"""One-line shell steps the README runs too: they write a walkthrough's input files."""


def readme_commands() -> list[str]:
    blocks = re.findall(r"```bash\n(.*?)```", README.read_text(), flags=re.S)
    lines = [line.strip() for block in blocks for line in block.splitlines()]
    return [line for line in lines if line.startswith(("minsub-orch ", *SETUP))]


def test_the_readme_shows_the_walkthrough() -> None:
    commands = readme_commands()
    for verb in (
        "launch",
        "status",
        "resume",
        "pool",
        "sql",
        "plot",
        "render",
        "config show",
        "config validate",
    ):
        assert any(c.startswith(f"minsub-orch {verb}") for c in commands), verb
    first = README.read_text().split("```bash\n", 1)[1].splitlines()
    assert first[0] == f"{INSTALL} && {QUICK_LAUNCH}"
    assert first[1] == f"{INSTALL_TESTS} && python -m pytest"


def test_ci_installs_as_the_readme_says() -> None:
    """CI proves the README's two commands: the same locked installs, then its test command."""
    ci = (README.parent / ".ci" / "run").read_text().splitlines()
    installs = [line.removeprefix("python -m ").split(" --quiet")[0] for line in ci]
    assert installs.count("pip install") == 2
    assert f"python -m {INSTALL.replace('pip install', 'pip install --quiet')}" in ci
    assert f"python -m {INSTALL_TESTS.replace('pip install', 'pip install --quiet')}" in ci
    assert "python -m pytest" in ci


def test_the_readme_offers_the_smoke_run_right_under_the_setup() -> None:
    after_setup = README.read_text().split("```", 2)[2].split("\n\n", 2)[1]
    assert "minsub-orch launch --preset smoke --workers 2" in " ".join(after_setup.split())


def readme_parts() -> tuple[list[str], list[str]]:
    """The README's commands before the quick preset's launch (a first run, walked through) and
    after it (configuration, trackers, demonstrators: each in a database of its own), which
    `tests/test_readme_configuration.py` runs beside this file's (the suite's longest work)."""
    commands = readme_commands()
    at = commands.index(QUICK_LAUNCH)
    return commands[:at], commands[at + 1 :]


def run_commands(commands: list[str], cwd: Path, ray_cluster: str) -> None:
    """Each command in a shell in `cwd`, in order, on the test session's Ray cluster
    (`$RAY_ADDRESS`, as on a cluster's head node: Ray's start is not what these commands show,
    and `tests/cli/test_cli.py` launches one of its own); each must succeed."""
    env = os.environ | {
        "RAY_USAGE_STATS_ENABLED": "0",
        "COLUMNS": "200",
        "RAY_ADDRESS": ray_cluster,
    }
    for command in commands:
        done = subprocess.run(
            command, shell=True, cwd=cwd, env=env, capture_output=True, text=True, timeout=600
        )
        assert done.returncode == 0, f"{command}\n{done.stdout}\n{done.stderr}"


@pytest.mark.slow
def test_the_first_run_walkthrough_runs(tmp_path: Path, ray_cluster: str) -> None:
    from tests.orchestrator.test_presets import check_the_smoke_run

    walkthrough, _ = readme_parts()
    assert len(walkthrough) >= 12
    assert walkthrough[0] == "minsub-orch launch --preset smoke --workers 2"
    run_commands(walkthrough, tmp_path, ray_cluster)
    assert (tmp_path / "run1.png").stat().st_size > 10_000
    assert (tmp_path / "cursor.gif").read_bytes()[:6] in (b"GIF87a", b"GIF89a")
    check_the_smoke_run(f"sqlite:///{tmp_path / 'minsub.db'}", 1)

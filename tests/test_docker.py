"""docker/: the entrypoint's roles and the compose file, tested without Docker (there is no Docker
engine on the development machines or in CI), and a local run beside a `ray start --head`.

- Every role of docker/entrypoint.sh with stand-ins for `ray` and `minsub-orch` that record their
  arguments and RAY_ADDRESS: what each role runs.
- `docker-compose config` (Debian's docker-compose, which CI installs) validates the compose file,
  and the coordinator service's own command and environment go through the entrypoint.
- On loopback, for real: a Ray head started by the entrypoint; `resume` through the entrypoint
  with only compose's RAY_HEAD runs its tasks on that head (issue 13: it ran them in the
  coordinator's own container), and a `launch` without `--address` on the same machine starts a
  Ray of its own instead of crashing on the head it finds there.
"""

from __future__ import annotations

import json
import os
import shutil
import sqlite3
import stat
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parent.parent
ENTRYPOINT = ROOT / "docker" / "entrypoint.sh"
COMPOSE = ROOT / "docker" / "compose.yaml"

RECORDER = """#!/usr/bin/env python3
import json, os, sys
with open(os.environ["STUB_LOG"], "a") as log:
    log.write(json.dumps({"argv": sys.argv, "RAY_ADDRESS": os.environ.get("RAY_ADDRESS")}) + "\\n")
"""


def run_entrypoint(
    tmp_path: Path, args: list[str], env: dict[str, str]
) -> tuple[subprocess.CompletedProcess[str], list[dict[str, Any]]]:
    """Run the entrypoint with `ray` and `minsub-orch` stand-ins first on PATH; what it ran."""
    stubs = tmp_path / "stubs"
    stubs.mkdir(exist_ok=True)
    for name in ("ray", "minsub-orch"):
        stub = stubs / name
        stub.write_text(RECORDER)
        stub.chmod(stub.stat().st_mode | stat.S_IXUSR)
    log = tmp_path / "calls.jsonl"
    log.unlink(missing_ok=True)
    base = {"PATH": f"{stubs}:/usr/bin:/bin", "STUB_LOG": str(log)}
    done = subprocess.run(
        ["bash", str(ENTRYPOINT), *args], env=base | env, capture_output=True, text=True
    )
    calls = [json.loads(line) for line in log.read_text().splitlines()] if log.exists() else []
    return done, calls


COMPOSE_ENV = {"RAY_HEAD": "ray-head:6379", "RAY_CPUS": "2"}

ROLES = {
    "head": (
        ["head"],
        ["ray", "start", "--head", "--port=6379", "--num-cpus=2", "--include-dashboard=false",
         "--disable-usage-stats", "--block"],
        None,
    ),
    "worker": (
        ["worker"],
        ["ray", "start", "--address=ray-head:6379", "--num-cpus=2", "--disable-usage-stats",
         "--block"],
        None,
    ),
    "coordinator": (
        ["coordinator", "--preset", "quick", "--workers", "4"],
        ["minsub-orch", "launch", "--address", "ray-head:6379", "--preset", "quick", "--workers",
         "4"],
        None,
    ),
    "no role: coordinator": ([], ["minsub-orch", "launch", "--address", "ray-head:6379"], None),
    "resume": (
        ["resume", "1", "--workers", "8"],
        ["minsub-orch", "resume", "1", "--workers", "8"],
        "ray-head:6379",
    ),
    "sweep": (["sweep", "s.toml"], ["minsub-orch", "sweep", "s.toml"], "ray-head:6379"),
}  # fmt: skip


MAKE_TOKEN = ["ray", "get-auth-token", "--generate"]
"""What the head runs before `ray start`: Ray 2.61 requires a token on every cluster."""


def _argv(call: dict[str, Any]) -> list[str]:
    return [Path(call["argv"][0]).name, *call["argv"][1:]]


@pytest.mark.parametrize("role", list(ROLES))
def test_each_role_runs_its_command_on_the_cluster(role: str, tmp_path: Path) -> None:
    args, expected, ray_address = ROLES[role]
    done, calls = run_entrypoint(tmp_path, args, COMPOSE_ENV)
    assert done.returncode == 0, done.stderr
    assert [_argv(c) for c in calls] == ([MAKE_TOKEN] if role == "head" else []) + [expected]
    assert calls[-1]["RAY_ADDRESS"] == ray_address


def test_the_head_makes_no_token_where_the_cluster_runs_without(tmp_path: Path) -> None:
    done, calls = run_entrypoint(tmp_path, ["head"], COMPOSE_ENV | {"RAY_AUTH_MODE": "disabled"})
    assert done.returncode == 0, done.stderr
    assert [_argv(c) for c in calls] == [ROLES["head"][1]]


def test_a_ray_address_of_the_users_own_wins_and_roles_need_the_head(tmp_path: Path) -> None:
    env = COMPOSE_ENV | {"RAY_ADDRESS": "elsewhere:6379"}
    _, calls = run_entrypoint(tmp_path, ["resume", "1"], env)
    assert calls[0]["RAY_ADDRESS"] == "elsewhere:6379"
    _, calls = run_entrypoint(tmp_path, ["status", "1"], {})
    assert calls[0]["RAY_ADDRESS"] is None  # no cluster named: a read command does not need one
    for role in ("worker", "coordinator"):
        done, calls = run_entrypoint(tmp_path, [role], {"RAY_CPUS": "2"})
        assert done.returncode != 0 and "set RAY_HEAD" in done.stderr and not calls


def test_the_compose_file_is_valid_and_its_coordinator_uses_the_cluster(tmp_path: Path) -> None:
    compose = shutil.which("docker-compose")
    if compose is None:
        pytest.skip("docker-compose is not installed (CI installs Debian's: .ci/run)")
    yaml = pytest.importorskip("yaml")
    done = subprocess.run(
        [compose, "-f", str(COMPOSE), "config"], capture_output=True, text=True, cwd=tmp_path
    )
    assert done.returncode == 0, done.stderr
    config = yaml.safe_load(done.stdout)
    assert set(config["services"]) == {"ray-head", "ray-worker", "coordinator"}
    assert config["networks"]["ray"]["internal"] is True
    coordinator = config["services"]["coordinator"]
    env = {k: str(v) for k, v in coordinator["environment"].items()}
    _, calls = run_entrypoint(tmp_path, [str(a) for a in coordinator["command"]], env)
    assert calls[0]["argv"][1:3] == ["launch", "--address"]
    assert calls[0]["argv"][3] == env["RAY_HEAD"]
    # `docker compose run --rm coordinator resume 1` replaces the command, not the environment.
    _, calls = run_entrypoint(tmp_path, ["resume", "1"], env)
    assert calls[0]["RAY_ADDRESS"] == env["RAY_HEAD"]
    head = config["services"]["ray-head"]
    _, calls = run_entrypoint(tmp_path, [str(a) for a in head["command"]], head["environment"])
    assert calls[-1]["argv"][1:3] == ["start", "--head"]
    # The head makes the cluster's token in its ~/.ray: every service mounts the same volume there.
    for name, service in config["services"].items():
        assert ("ray-auth", "/root/.ray") in map(_mount, service["volumes"]), name


def _mount(volume: str | dict[str, str]) -> tuple[str, str]:
    """(source, target) of a volume as `docker-compose config` writes it: v1 a string
    `source:target[:mode]`, v2 a mapping."""
    if isinstance(volume, dict):
        return volume["source"], volume["target"]
    source, target = volume.split(":")[:2]
    return source, target


# On loopback, for real -------------------------------------------------------------------------


@dataclass(frozen=True)
class Head:
    address: str
    node_id: str
    env: dict[str, str]
    """RAY_TMPDIR of the head: a bare `ray.init()` with it finds the head, as it would find a
    `ray start --head` in /tmp/ray; without RAY_ADDRESS. HOME: the one whose ~/.ray/auth_token
    the head made, as compose's volume `ray-auth` shares it."""


RAY_SETTINGS = ("RAY_ADDRESS", "RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH", "RAY_AUTH_MODE")


@pytest.fixture(scope="module")
def head() -> Iterator[Head]:
    """A Ray head (2 CPUs) started by the entrypoint's `head` role in a temporary folder of its
    own, so that neither it nor the tests disturb any other Ray on this machine, in a fresh HOME
    and without the session's token: the entrypoint must make the cluster's token itself."""
    from tests.support import RayNode, free_ports, short_temp_dir

    port, agent_port = free_ports(2)
    temp = short_temp_dir()
    env = {k: v for k, v in os.environ.items() if k not in RAY_SETTINGS}
    env |= {"RAY_TMPDIR": temp, "RAY_CPUS": "2", "RAY_USAGE_STATS_ENABLED": "0"}
    env["HOME"] = str(Path(temp) / "home")
    Path(env["HOME"]).mkdir()
    node = RayNode(
        [
            f"--port={port}",
            "--node-ip-address=127.0.0.1",
            f"--dashboard-agent-listen-port={agent_port}",
        ],
        ready_port=port,
        launcher=["bash", str(ENTRYPOINT), "head"],
        env=env,
    )
    try:
        address = f"127.0.0.1:{port}"
        probe = "import ray, sys; ray.init(address=sys.argv[1], log_to_driver=False); "
        probe += "print(ray.get_runtime_context().get_node_id())"
        probed = subprocess.run(
            [sys.executable, "-c", probe, address],
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert probed.returncode == 0, probed.stderr
        node_id = probed.stdout.split()[-1]
        assert (Path(env["HOME"]) / ".ray" / "auth_token").stat().st_size > 0
        yield Head(address, node_id, env)
    finally:
        node.kill()
        shutil.rmtree(temp, ignore_errors=True)


def _nodes(db: Path) -> set[str]:
    with sqlite3.connect(db) as conn:
        rows = conn.execute("SELECT DISTINCT node_id FROM jobs WHERE state = 'done'").fetchall()
    return {row[0] for row in rows}


@pytest.mark.slow
@pytest.mark.cluster
def test_resume_through_the_entrypoint_runs_on_the_cluster(head: Head, tmp_path: Path) -> None:
    from db.open import open_writable
    from orchestrator.coordinator import create_run
    from tests.support import tiny_config

    exe = shutil.which("minsub-orch")
    assert exe, "the console script is installed"
    db = tmp_path / "minsub.db"
    create_run(open_writable(str(db)), tiny_config(iterations=1))  # a run not driven yet
    env = head.env | {"RAY_HEAD": head.address, "PATH": f"{Path(exe).parent}:{os.environ['PATH']}"}
    args = ["resume", "1", "--workers", "2", "--db", str(db), "--storage", str(tmp_path / "r")]
    done = subprocess.run(
        ["bash", str(ENTRYPOINT), *args],
        env=env,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert _nodes(db) == {head.node_id}


@pytest.mark.slow
@pytest.mark.cluster
def test_launch_without_address_beside_a_running_head_starts_its_own_ray(
    head: Head, tmp_path: Path
) -> None:
    from orchestrator.config import config_to_toml
    from tests.support import tiny_config

    config = tmp_path / "tiny.toml"
    config.write_text(config_to_toml(tiny_config(iterations=1), preset="smoke"))
    db = tmp_path / "minsub.db"
    args = ["--config", str(config), "--workers", "2", "--db", str(db), "--storage", str(tmp_path)]
    done = subprocess.run(
        [sys.executable, "-m", "cli", "launch", *args],
        env=head.env | {"PYTHONPATH": str(ROOT)},
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "Traceback" not in done.stderr
    nodes = _nodes(db)
    assert nodes and head.node_id not in nodes  # its own local Ray, not the head it found


@pytest.mark.slow
@pytest.mark.cluster
def test_a_coordinator_with_another_clusters_token_is_refused_in_one_line(
    head: Head, tmp_path: Path
) -> None:
    db = tmp_path / "minsub.db"
    args = ["--preset", "smoke", "--workers", "1", "--address", head.address, "--db", str(db)]
    done = subprocess.run(
        [sys.executable, "-m", "cli", "launch", *args],
        env=head.env | {"PYTHONPATH": str(ROOT), "RAY_AUTH_TOKEN": "0" * 64},
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 2, done.stdout + done.stderr
    assert f"the Ray cluster at {head.address} refused this machine's token" in done.stderr
    assert "Traceback" not in done.stderr

"""Test support: tiny configs on the small test environment and an in-process dispatcher."""

from __future__ import annotations

import contextlib
import os
import shlex
import shutil
import signal
import socket
import sqlite3
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sqlalchemy import create_engine, select, text

from db.engine import make_engine, resolve_url, session_scope
from db.models import Iteration, Job, Model, PoolEvent, Run
from orchestrator.config import ExperimentConfig, preset_dict
from orchestrator.dispatcher import TaskOutcome, execute_job
from orchestrator.loading import build_config

SMOKE_NOVICES = [
    {key: value for key, value in novice.items() if key != "timesteps"}
    for novice in preset_dict("smoke")["pool"]["novices"]
]
"""The smoke preset's novices, each at the pool's budget (the preset trains one longer)."""

TINY = {
    "iterations": 3,
    "candidates": 2,
    "candidate_timesteps": 256,
    "eval_episodes": 3,
    "report_episodes": 2,
    "final_report_episodes": 4,
    "pool": {"timesteps": 512, "novices": SMOKE_NOVICES},
    "hyperparams": {"n_steps": 128, "batch_size": 64, "n_epochs": 2},
    # The fixed rule (ALGORITHM.md 7.1) unless a test asks for sequential selection: a test's
    # decisions rest on the episodes it scripts.
    "selection": {"max_episodes": None},
}


def tiny_config(**overrides: Any) -> ExperimentConfig:
    """The smoke preset at a budget of seconds."""
    merged = {**TINY, **overrides}
    return build_config(preset="smoke", overrides=merged)


_DONE: dict[str, Any] = {}
"""Job key -> the `JobResult` an `InlineDispatcher` got for it, for the whole test session."""


def _memo_key(spec: Any, parent: Any) -> str | None:
    """A job's key where its result may be remembered: a job is a pure function of its key on
    one machine (ALGORITHM.md section 8), unless it writes files a test may look for (TensorBoard
    logs, checkpoints)."""
    from workers.model_bytes import model_hash

    train = spec.train
    if train is not None and (train.tensorboard_dir or train.checkpoint_every):
        return None
    return str(spec.key(None if parent is None else model_hash(parent)))


class InlineDispatcher:
    """Runs each submitted job in this process, one per `wait` (no Ray): fast and deterministic.

    `fail(key, attempt)` returning True makes that attempt's training raise inside the worker
    function. `executions` lists the job ids in the order their trainings ran. A job whose key
    an earlier job of the test session had (the tests drive many runs of one tiny config) gets
    that job's result without training again (`_memo_key`).
    """

    workers = 2

    def __init__(self, fail: Callable[[int, int], bool] | None = None) -> None:
        self.queue: list[tuple[int, Any, Any]] = []
        self.fail = fail or (lambda key, attempt: False)
        self.executions: list[int] = []

    @property
    def in_flight(self) -> int:
        return len(self.queue)

    def share(self, model_id: int, data: bytes) -> bytes:
        return data

    def submit(self, key: int, spec: Any, parent: Any) -> str:
        self.queue.append((key, spec, parent))
        return f"inline-{key}-{len(self.executions)}"

    def wait(self, timeout: float) -> list[TaskOutcome]:
        if not self.queue:
            return []
        key, spec, parent = self.queue.pop(0)
        self.executions.append(key)
        if self.fail(key, self.executions.count(key)):
            return [execute_job(key, spec, parent, None, _diverge)]
        memo = _memo_key(spec, parent)
        if memo is not None and memo in _DONE:
            now = time.time()
            return [TaskOutcome(key, _DONE[memo], None, None, "inline", None, now, now)]
        outcome = execute_job(key, spec, parent, None)
        if memo is not None and outcome.result is not None:
            _DONE[memo] = outcome.result
        return [outcome]

    def progress(self) -> dict[int, tuple[int, int, float]]:
        return {}

    def cancel_all(self) -> list[int]:
        keys = [k for k, _, _ in self.queue]
        self.queue.clear()
        return keys


def _diverge(spec: Any, **_: Any) -> Any:
    """A training that raises, as a NaN in the loss would (the job a failing task runs)."""
    print("rollout 3: mean reward -inf")
    warnings.warn("the policy's log-std overflowed", RuntimeWarning, stacklevel=1)
    raise FloatingPointError("NaN in the policy loss (injected by the test)")


def copy_sqlite(source: str | Path, target: Path) -> Path:
    """`target`, a copy of the SQLite database `source`, through SQLite's backup: a file copy
    could miss committed pages still in the WAL."""
    with sqlite3.connect(source) as src, sqlite3.connect(target) as dst:
        src.backup(dst)
    return target


def free_ports(count: int) -> list[int]:
    """`count` distinct loopback ports free now. The sockets stay bound until all are taken:
    ports taken one after another can repeat (the kernel hands a just-closed port out again),
    and a Ray node given the same port twice exits at start."""
    with contextlib.ExitStack() as stack:
        sockets = [stack.enter_context(socket.socket()) for _ in range(count)]
        for s in sockets:
            s.bind(("127.0.0.1", 0))
        return [int(s.getsockname()[1]) for s in sockets]


def free_port() -> int:
    """One loopback port free now; a node that needs several takes them from `free_ports`."""
    return free_ports(1)[0]


def final_state(url: str, run_id: int) -> dict[str, Any]:
    """Everything a run decided, keyed by what things are (never by row ids)."""
    engine = make_engine(url)
    with session_scope(engine) as s:
        models = {
            m.id: m.artifact_hash for m in s.scalars(select(Model).where(Model.run_id == run_id))
        }
        its = s.scalars(
            select(Iteration).where(Iteration.run_id == run_id).order_by(Iteration.index)
        )
        iterations = [
            (
                it.index,
                it.state,
                it.weights,
                it.alphas,
                it.weights_next,
                it.alphas_next,
                it.gamma,
                it.gamma_exact,
                it.subdominance,
                it.support_counts,
                it.learner_features,
                models.get(it.chosen_model_id or -1),
                it.chosen_candidate,
                models.get(it.best_model_id or -1),
            )
            for it in its
        ]
        svs = sorted(
            (feature, demonstration, models[model_id], hinge)
            for feature, demonstration, model_id, hinge in s.execute(
                text(
                    "SELECT sv.feature, sv.demonstration, sv.model_id, sv.hinge "
                    "FROM support_vectors sv JOIN iterations i ON i.id = sv.iteration_id "
                    "WHERE i.run_id = :run"
                ),
                {"run": run_id},
            )
        )
        events = sorted(
            (e.iteration, e.event, e.member_rank, models[e.model_id], e.reason)
            for e in s.scalars(select(PoolEvent).where(PoolEvent.run_id == run_id))
        )
        run = s.get(Run, run_id)
        assert run is not None
        return {
            "state": run.state,
            "scales": run.scales,
            "best": models.get(run.best_model_id or -1),
            "iterations": iterations,
            "support_vectors": svs,
            "pool_events": events,
        }


class RayNode:
    """One `ray start ... --block` node in its own process session, so that it, and only it, can
    be stopped (or killed, to simulate losing a machine): `ray stop` would stop every Ray on the
    machine, a user's own included."""

    def __init__(
        self,
        args: list[str],
        *,
        ready_port: int,
        launcher: list[str] | None = None,
        env: dict[str, str] | None = None,
    ) -> None:
        """`ray start ARGS`, or `LAUNCHER ARGS` (a script that execs `ray start`, such as
        docker/entrypoint.sh), in the environment `env` (default this process's)."""
        ray = shutil.which("ray")
        assert ray, "the ray CLI is installed with ray[tune]"
        self.process = subprocess.Popen(
            [*(launcher or [ray, "start"]), *args, "--block", "--disable-usage-stats"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=(os.environ if env is None else env) | {"RAY_USAGE_STATS_ENABLED": "0"},
            start_new_session=True,
        )
        deadline = time.monotonic() + 120  # a busy machine starts a raylet slowly
        while time.monotonic() < deadline:
            try:
                with socket.create_connection(("127.0.0.1", ready_port), timeout=1):
                    return
            except OSError:
                if self.process.poll() is not None:
                    raise RuntimeError(f"ray start {' '.join(args)} exited") from None
                time.sleep(0.3)
        self.kill()
        raise TimeoutError(f"ray start {' '.join(args)}: port {ready_port} never opened")

    def kill(self) -> None:
        """SIGKILL the node's whole process group: its raylet, its workers, its services."""
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.process.pid, signal.SIGKILL)
        self.process.wait(timeout=30)


def wait_for_nodes(address: str, count: int) -> None:
    """Return once `count` nodes of the Ray cluster at `address` are alive. A node's ports open
    before it has joined the cluster, seconds earlier on a busy machine, so a run started at once
    may never see it. (A driver of its own, so that this process stays free of Ray.)"""
    script = (
        "import sys, time, ray\n"
        "ray.init(address=sys.argv[1], log_to_driver=False)\n"
        "while sum(node['Alive'] for node in ray.nodes()) < int(sys.argv[2]):\n"
        "    time.sleep(0.5)\n"
    )
    subprocess.run(
        [sys.executable, "-c", script, address, str(count)],
        check=True,
        capture_output=True,
        timeout=180,
        env=os.environ | {"RAY_USAGE_STATS_ENABLED": "0"},
    )


def short_temp_dir() -> str:
    """Ray's socket paths must fit in 107 bytes: pytest's tmp_path is too deep for them."""
    return tempfile.mkdtemp(prefix="ray-", dir="/tmp")


def drive_inline(
    url: str, config: ExperimentConfig, storage: Path, dispatcher: Any = None
) -> tuple[int, str]:
    """Create a run of `config` in `url` and drive it in this process (no Ray): (run id, state)."""
    from db.schema import upgrade
    from orchestrator.coordinator import Coordinator, create_run

    engine = make_engine(url)
    upgrade(engine)
    run_id = create_run(engine, config, storage_root=storage)
    coordinator = Coordinator(
        engine,
        run_id,
        storage_root=storage,
        dispatcher=dispatcher or InlineDispatcher(),
        poll_interval=0.0,
    )
    return run_id, coordinator.drive()


def uninterrupted_state(folder: Path, config: ExperimentConfig) -> dict[str, Any]:
    """What an uninterrupted run of `config` decides (`final_state`), driven in this process in a
    database under `folder`: without Ray, the same decisions (ALGORITHM.md section 8)."""
    url = f"sqlite:///{folder / 'minsub.db'}"
    assert drive_inline(url, config, folder / "runs") == (1, "done")
    return final_state(url, 1)


CLI = [sys.executable, "-m", "cli"]


def minsub(
    args: list[str], *, env: dict[str, str] | None = None, **kw: Any
) -> subprocess.CompletedProcess[str]:
    """`minsub-orch ARGS` in a process of its own, with `env` added to the environment."""
    return subprocess.run(
        [*CLI, *args],
        # Ctrl-C must reach the coordinator even when the tests run in a background job, whose
        # children inherit an ignored SIGINT.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        capture_output=True,
        text=True,
        env=os.environ | (env or {}),
        timeout=300,
        **kw,
    )


Jobs = dict[tuple[str, int, int], tuple[str, int]]
"""`job_snapshot`'s: (kind, iteration, slot) -> (state, attempts)"""


def assert_kept(before: Jobs, after: Jobs) -> None:
    """No job done in `before` was trained again by `after`."""
    for key, (state, attempts) in before.items():
        if state == "done":
            assert after[key] == ("done", attempts), key


def assert_resumed_as_uninterrupted(url: str, before: Jobs, reference: dict[str, Any]) -> None:
    """No job done before the fault was trained again, none is left open, and the run decided
    what the uninterrupted one did."""
    after = job_snapshot(url)
    assert_kept(before, after)
    assert all(state == "done" for state, _ in after.values())
    assert final_state(url, 1) == reference


def job_snapshot(url: str) -> Jobs:
    """Every job of the database by what it is: (kind, iteration, slot) -> (state, attempts)."""
    with session_scope(make_engine(url)) as s:
        return {
            (j.kind, j.iteration, j.slot): (j.state, j.attempts) for j in s.scalars(select(Job))
        }


def integrity(url: str) -> str:
    """SQLite's `PRAGMA integrity_check` of the database at `url`: "ok" when it is sound."""
    with sqlite3.connect(url.removeprefix("sqlite:///")) as conn:
        return str(conn.execute("PRAGMA integrity_check").fetchone()[0])


def postgres_bin() -> Path | None:
    """The newest installed PostgreSQL's server binaries (Debian's layout), or None."""
    found = sorted(
        Path("/usr/lib/postgresql").glob("*/bin"),
        key=lambda p: [int(x) for x in p.parent.name.split(".") if x.isdigit()],
    )
    return found[-1] if found and (found[-1] / "initdb").exists() else None


class PostgresServer:
    """A throwaway PostgreSQL cluster on loopback, made and started as .ci/run does CI's
    (`initdb`, `pg_ctl`; as the `postgres` user when running as root), which a test can stop and
    start again under a run."""

    def __init__(self, bin_dir: Path) -> None:
        self.bin = bin_dir
        self.port = free_port()
        # Outside pytest's tmp_path, which the `postgres` user cannot enter.
        self.folder = Path(tempfile.mkdtemp(prefix="minsub-pg-", dir="/tmp"))
        self.data = self.folder / "data"
        if os.geteuid() == 0:
            shutil.chown(self.folder, "postgres")
        self._as_server_user(["initdb", "-D", str(self.data), "-A", "trust", "-U", "minsub"])
        self.start()

    def _as_server_user(self, command: list[str]) -> None:
        argv = [str(self.bin / command[0]), *command[1:]]
        if os.geteuid() == 0:  # the server refuses to run as root
            argv = ["su", "postgres", "-c", shlex.join(argv)]
        subprocess.run(argv, check=True, capture_output=True, timeout=120)

    def start(self) -> None:
        options = f"-p {self.port} -k {self.folder} -c listen_addresses=127.0.0.1 -c fsync=off"
        log = str(self.folder / "server.log")
        self._as_server_user(
            ["pg_ctl", "-D", str(self.data), "-w", "-l", log, "-o", options, "start"]
        )

    def stop(self, mode: str = "fast") -> None:
        self._as_server_user(["pg_ctl", "-D", str(self.data), "-w", "-m", mode, "stop"])

    def database(self, name: str) -> str:
        """A new, empty database's URL."""
        admin = create_engine(resolve_url(self.url("postgres")), isolation_level="AUTOCOMMIT")
        with admin.connect() as conn:
            conn.execute(text(f"CREATE DATABASE {name}"))
        admin.dispose()
        return self.url(name)

    def url(self, database: str) -> str:
        return f"postgresql://minsub@127.0.0.1:{self.port}/{database}"

    def remove(self) -> None:
        with contextlib.suppress(subprocess.CalledProcessError):
            self.stop("immediate")
        shutil.rmtree(self.folder, ignore_errors=True)

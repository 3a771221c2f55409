"""Faults a run survives (docs/CLUSTER.md, "What survives what"): its PostgreSQL server restarted
under it, a write that fails (a commit; an artifact on a full disk), an artifact damaged before
a resume. Each ends in exactly the state
of an uninterrupted run, with nothing lost and nothing trained twice but the jobs in flight.

Each coordinator is a real `minsub-orch` process on a Ray cluster shared by this module, driven
to the moment by `MINSUB_FAILPOINT` (orchestrator/failpoints.py); the PostgreSQL server is this
module's own, so that it can be stopped and started (docs/DESIGN-NOTES.md, "A database that
fails").
"""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import select

from cli.common import STORAGE_FAILED
from db.engine import make_engine, session_scope
from db.models import Iteration, Job, Model
from orchestrator.artifacts import ArtifactWriteError, read_artifact, write_artifact
from orchestrator.failpoints import failpoint
from tests.support import (
    CLI,
    Jobs,
    PostgresServer,
    assert_kept,
    assert_resumed_as_uninterrupted,
    final_state,
    integrity,
    job_snapshot,
    minsub,
    postgres_bin,
)

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def postgres() -> Iterator[PostgresServer]:
    pytest.importorskip("psycopg", reason="the postgres extra is not installed")
    bin_dir = postgres_bin()
    if bin_dir is None:
        pytest.skip(
            "no PostgreSQL server binaries under /usr/lib/postgresql/*/bin (apt-get "
            "install postgresql)"
        )
    server = PostgresServer(bin_dir)
    try:
        yield server
    finally:
        server.remove()


def args(url: str, cluster: str, storage: Path) -> list[str]:
    return ["--address", cluster, "--db", url, "--storage", str(storage)]


class Stopped:
    """A `minsub-orch` process run until a `STOP` failpoint freezes it (`SIGSTOP`)."""

    def __init__(self, command: list[str], failpoint: str, folder: Path) -> None:
        self.out, self.err = folder / "stdout.txt", folder / "stderr.txt"
        with self.out.open("w") as out, self.err.open("w") as err:
            self.process = subprocess.Popen(
                [*CLI, *command],
                stdout=out,
                stderr=err,
                env=os.environ | {"MINSUB_FAILPOINT": f"{failpoint}:STOP"},
            )
        deadline = time.monotonic() + 300
        while self._state() != "T":
            assert self.process.poll() is None, self.output()
            assert time.monotonic() < deadline, "the failpoint was never reached"
            time.sleep(0.2)

    def _state(self) -> str:
        stat = Path(f"/proc/{self.process.pid}/stat").read_text()
        return stat.rpartition(")")[2].split()[0]

    def go_on(self) -> None:
        os.kill(self.process.pid, signal.SIGCONT)

    def exit_code(self) -> int:
        try:
            return self.process.wait(timeout=300)
        finally:
            if self.process.poll() is None:
                self.process.kill()

    def output(self) -> str:
        return self.out.read_text() + self.err.read_text()


def test_a_postgres_restart_between_transactions_is_waited_for(
    postgres: PostgresServer,
    ray_cluster: str,
    config_file: Path,
    reference: dict[str, Any],
    tmp_path: Path,
) -> None:
    url = postgres.database("between")
    # Frozen right after the first candidate is stored, the other one still training: the
    # server goes away, the coordinator goes on, and its next transaction finds no server.
    run = Stopped(
        ["launch", "--config", str(config_file), *args(url, ray_cluster, tmp_path / "runs")],
        "candidate_job_stored:1",
        tmp_path,
    )
    postgres.stop()
    run.go_on()
    time.sleep(3)
    postgres.start()
    assert run.exit_code() == 0, run.output()
    assert "database unreachable" in run.output()
    assert final_state(url, 1) == reference
    # Nothing was lost and nothing ran twice: every job done at its first attempt.
    assert set(job_snapshot(url).values()) == {("done", 1)}


def test_a_postgres_restart_inside_a_transaction_stops_the_run_and_resume_ends_it(
    postgres: PostgresServer,
    ray_cluster: str,
    config_file: Path,
    reference: dict[str, Any],
    tmp_path: Path,
) -> None:
    url = postgres.database("inside")
    storage = tmp_path / "runs"
    common = args(url, ray_cluster, storage)
    # Frozen inside the update's transaction, its connection in hand: the server restarts, and
    # the connection is gone when the update goes on.
    run = Stopped(["launch", "--config", str(config_file), *common], "before_update:1", tmp_path)
    postgres.stop()
    postgres.start()
    run.go_on()
    assert run.exit_code() == STORAGE_FAILED, run.output()
    assert f"continue with `minsub-orch resume 1 --db {url} --storage {storage}`" in run.output()
    before = job_snapshot(url)
    resumed = minsub(["resume", "1", *common])
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert_resumed_as_uninterrupted(url, before, reference)


def stopped_by_a_failed_write(
    command: list[str], failpoint: str, *, url: str, storage: Path, done_before: Jobs
) -> tuple[str, Jobs]:
    """`minsub-orch COMMAND` stopped by `failpoint`: exit `STORAGE_FAILED` and one line that ends
    with the resume command, a sound database, no artifact half-written (its temporary file),
    and every job done before (`done_before`) kept as it was. Returns that line and the jobs."""
    failed = minsub(command, env={"MINSUB_FAILPOINT": failpoint})
    assert failed.returncode == STORAGE_FAILED, failed.stdout + failed.stderr
    [line] = [x for x in failed.stderr.splitlines() if x.startswith("error: run 1 stopped: ")]
    assert line.endswith(f"continue with `minsub-orch resume 1 --db {url} --storage {storage}`")
    assert integrity(url) == "ok"
    assert not [p.name for p in storage.rglob("*") if ".tmp" in p.name]
    jobs = job_snapshot(url)
    assert_kept(done_before, jobs)
    return line, jobs


def test_each_failed_write_stops_the_run_cleanly_and_resume_ends_it(
    ray_cluster: str, config_file: Path, reference: dict[str, Any], tmp_path: Path
) -> None:
    """A full disk under an artifact, a full database and a locked one, met by one run in turn
    (one run for the three: they share the stop and the resume, and each launch or resume of a
    run costs seconds); the last resume ends as an uninterrupted run."""
    url, storage = f"sqlite:///{tmp_path / 'minsub.db'}", tmp_path / "runs"
    common = args(url, ray_cluster, storage)
    # The first candidate is stored; the next artifact written (the other one's) is refused. One
    # worker: with two, both candidates could be stored in one wait's commit, and the refused
    # artifact would be the next iteration's.
    line, jobs = stopped_by_a_failed_write(
        ["launch", "--config", str(config_file), *common, "--workers", "1"],
        "candidate_job_stored:1:ENOSPC",
        url=url,
        storage=storage,
        done_before={},
    )
    assert "stopped: the storage is full (No space left on device: " in line
    assert "; finished trainings are kept: once there is space again, " in line
    refused = Path(line.split("device: ", 1)[1].split(");", 1)[0])
    assert refused.parent == storage / "run-1" / "models"
    assert not refused.exists()
    assert ("candidate", "done") in {(kind, state) for (kind, _, _), (state, _) in jobs.items()}
    # Resumed, that candidate trains again and its artifact is written; the update's commit
    # fails (the database's disk full).
    line, jobs = stopped_by_a_failed_write(
        ["resume", "1", *common], "before_update:1:FULL", url=url, storage=storage, done_before=jobs
    )
    assert "stopped: the database failed (database or disk is full); " in line
    assert refused.exists()
    # Resumed again: the commit after iteration 1's first stored candidate finds it locked.
    line, jobs = stopped_by_a_failed_write(
        ["resume", "1", *common],
        "candidate_job_stored:1:LOCKED",
        url=url,
        storage=storage,
        done_before=jobs,
    )
    assert "stopped: the database failed (database is locked); " in line
    resumed = minsub(["resume", "1", *common])
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert integrity(url) == "ok"
    assert_resumed_as_uninterrupted(url, jobs, reference)


def test_an_artifact_the_disk_refuses_leaves_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("MINSUB_FAILPOINT", "here:1:ENOSPC")
    failpoint("here")
    data = b"a model" * 10_000
    with pytest.raises(ArtifactWriteError) as raised:
        write_artifact(tmp_path, data, "abc")
    path = tmp_path / "models" / "abc.zip"
    assert (raised.value.errno, raised.value.filename) == (errno.ENOSPC, str(path))
    assert list(path.parent.iterdir()) == []
    # Armed once: the next write is whole.
    assert write_artifact(tmp_path, data, "abc").read_bytes() == data


def test_a_damaged_artifact_a_later_job_needs_is_remade_on_resume(
    ray_cluster: str, config_file: Path, reference: dict[str, Any], tmp_path: Path
) -> None:
    url = f"sqlite:///{tmp_path / 'minsub.db'}"
    common = args(url, ray_cluster, tmp_path / "runs")
    # Killed once a candidate of iteration 1 is stored: the other one, which warm-starts from
    # iteration 0's chosen model, and that model's report jobs are still to run.
    killed = minsub(
        ["launch", "--config", str(config_file), *common],
        env={"MINSUB_FAILPOINT": "candidate_job_stored:3"},
    )
    assert killed.returncode == -signal.SIGKILL, killed.stdout + killed.stderr
    with session_scope(make_engine(url)) as s:
        chosen = s.scalars(select(Iteration).where(Iteration.index == 0)).one().chosen_model_id
        model = s.get(Model, chosen)
        assert model is not None and model.job_id is not None
        maker = s.get(Job, model.job_id)
        assert maker is not None and maker.state == "done"
        needing = [
            j for j in s.scalars(select(Job)) if j.state != "done" and j.spec["parent_model_id"]
        ]
        assert chosen in {j.spec["parent_model_id"] for j in needing}
        artifact, digest, maker_key = Path(model.artifact_path), model.artifact_hash, maker.id
    whole = artifact.read_bytes()
    artifact.write_bytes(whole[: len(whole) // 2])  # truncated

    before = job_snapshot(url)
    resumed = minsub(["resume", "1", *common])
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    # Remade: the same model by its content hash (its bytes hold the training's clock too).
    assert read_artifact(artifact, digest)
    after = job_snapshot(url)
    with session_scope(make_engine(url)) as s:
        job = s.get(Job, maker_key)
        assert job is not None
        key = (job.kind, job.iteration, job.slot)
    assert after[key] == ("done", before[key][1] + 1)  # trained once more, to remake it
    assert_resumed_as_uninterrupted(url, {k: v for k, v in before.items() if k != key}, reference)
    log = (tmp_path / "runs" / "run-1" / "run.log").read_text()
    assert f"job {maker_key} trains again to remake it" in log

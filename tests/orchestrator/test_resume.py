"""Resume after `kill -9` of the coordinator, at each dangerous moment (docs/ARCHITECTURE.md,
"How resume works"): the resumed run ends in exactly the state of an uninterrupted one.

Each coordinator is a real `minsub-orch` process on a Ray cluster shared by this module; the
`MINSUB_FAILPOINT` hook SIGKILLs it at a named point (orchestrator/failpoints.py).
"""

from __future__ import annotations

import signal
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import select

from db.engine import make_engine, session_scope
from db.models import Job
from orchestrator.config import config_to_toml
from tests.support import (
    Jobs,
    assert_kept,
    assert_resumed_as_uninterrupted,
    final_state,
    integrity,
    job_snapshot,
    minsub,
    tiny_config,
)

pytestmark = pytest.mark.slow

DANGEROUS_MOMENTS = [
    "pool_init_job_stored:2",  # during pool initialisation
    "candidate_job_stored:1",  # while candidates are training
    "before_update:1",  # the iteration's last job is stored, its update is not
    "augmentation:1",  # inside the update's transaction, during augmentation
]
"""In the order one run meets them (iteration 0's): each one kills the process that resumed the
run from the one before."""


def test_a_coordinator_killed_at_each_dangerous_moment_resumes_to_the_uninterrupted_state(
    ray_cluster: str, config_file: Path, reference: dict[str, Any], tmp_path: Path
) -> None:
    """One run killed at every moment in turn, the launch at the first and each resume at the
    next (a kill of a resumed run is as dangerous as one of a new run, and each coordinator
    process costs seconds); after every kill no finished job is lost or trained again, and the
    last resume ends in the uninterrupted run's state."""
    url = f"sqlite:///{tmp_path / 'minsub.db'}"
    common = ["--address", ray_cluster, "--db", url, "--storage", str(tmp_path / "runs")]
    before: Jobs = {}
    command = ["launch", "--config", str(config_file), *common]
    for failpoint in DANGEROUS_MOMENTS:
        killed = minsub(command, env={"MINSUB_FAILPOINT": failpoint})
        assert killed.returncode == -signal.SIGKILL, (failpoint, killed.stdout + killed.stderr)
        assert integrity(url) == "ok", failpoint
        after = job_snapshot(url)
        assert_kept(before, after)
        before, command = after, ["resume", "1", *common]
    resumed = minsub(command)
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert integrity(url) == "ok"
    assert_resumed_as_uninterrupted(url, before, reference)


def test_ctrl_c_leaves_running_jobs_pending_and_says_how_to_resume(
    ray_cluster: str, config_file: Path, reference: dict[str, Any], tmp_path: Path
) -> None:
    url = f"sqlite:///{tmp_path / 'minsub.db'}"
    common = ["--address", ray_cluster, "--db", url, "--storage", str(tmp_path / "runs")]
    # SIGINT (what Ctrl-C sends) right after the first candidates are marked running: the same
    # moment on every machine, however fast, with none of them finished (at the first candidate
    # stored, the other could have been stored in the same wait: a commit per wait).
    interrupted = minsub(
        ["launch", "--config", str(config_file), *common],
        env={"MINSUB_FAILPOINT": "candidate_job_started:1:INT"},
    )
    assert interrupted.returncode == 130, interrupted.stdout + interrupted.stderr
    assert "minsub-orch resume 1" in interrupted.stderr
    with session_scope(make_engine(url)) as s:
        from db.models import Run

        run = s.get(Run, 1)
        assert run is not None and run.state == "interrupted"
        jobs = list(s.scalars(select(Job)))
        assert "running" not in {j.state for j in jobs}
        assert any(j.state == "pending" and "interrupted" in (j.error or "") for j in jobs)
    assert integrity(url) == "ok"
    resumed = minsub(["resume", "1", *common])
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert final_state(url, 1) == reference


SEQUENTIAL = {"round_episodes": 3, "max_episodes": 9, "confidence": 0.9}


def _selection(url: str) -> list[Any]:
    """What each iteration's sequential selection spent, and its selection jobs by what they are."""
    from db.models import Iteration

    with session_scope(make_engine(url)) as s:
        spent = [
            (it.index, it.selection_episodes, it.chosen_episodes, it.confident_gamma)
            for it in s.scalars(select(Iteration).order_by(Iteration.index))
        ]
        rounds = sorted(
            (j.iteration, j.slot, tuple(j.spec["eval_seeds"]))
            for j in s.scalars(select(Job).where(Job.kind == "selection"))
        )
    return [spent, rounds]


def test_a_coordinator_killed_inside_a_selection_round_resumes_to_the_same_decisions(
    ray_cluster: str, tmp_path: Path
) -> None:
    """ALGORITHM.md 7.2: kill -9 right after the first selection round job is stored; the
    resumed run makes the same decisions as an uninterrupted one, rounds included."""
    config = tmp_path / "sequential.toml"
    tiny = tiny_config(iterations=1, candidates=3, selection=SEQUENTIAL)
    config.write_text(config_to_toml(tiny, preset="smoke"))
    runs = {}
    for name, env in (("whole", {}), ("killed", {"MINSUB_FAILPOINT": "selection_job_stored:1"})):
        url = f"sqlite:///{tmp_path / f'{name}.db'}"
        common = ["--address", ray_cluster, "--db", url, "--storage", str(tmp_path / name)]
        first = minsub(["launch", "--config", str(config), *common], env=env)
        runs[name] = (url, common, first)
    whole_url, _, whole = runs["whole"]
    assert whole.returncode == 0, whole.stdout + whole.stderr
    assert _selection(whole_url)[1], "scenario: the uninterrupted run has selection rounds"
    url, common, killed = runs["killed"]
    assert killed.returncode == -signal.SIGKILL, killed.stdout + killed.stderr
    assert integrity(url) == "ok"
    resumed = minsub(["resume", "1", *common])
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert final_state(url, 1) == final_state(whole_url, 1)
    assert _selection(url) == _selection(whole_url)

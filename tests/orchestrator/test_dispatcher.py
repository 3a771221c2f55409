"""The Ray edge: a dispatcher runs the plain function it is given, hands back every outcome (an
exception as data), and a task that does not train loads no torch (what keeps the synthetic job
stream of bench/synthetic.py light, and the progress board's process small)."""

from __future__ import annotations

import json
import pickle
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import ray

from orchestrator.cluster import RayLostError
from orchestrator.dispatcher import RayDispatcher, _outcome, init_ray
from workers.outcome import JobResult, TaskOutcome
from workers.rollout import EpisodeRecord
from workers.specs import JobSpec, TrainSpec

ROOT = Path(__file__).resolve().parents[2]
CURSOR = "minsub/CursorPointing-v0"

PROBE = """
import json, pickle, sys
import orchestrator.dispatcher
pickle.loads(sys.stdin.buffer.read())
print(json.dumps(sorted(sys.modules)))
"""


def _episode(seed: int) -> EpisodeRecord:
    return EpisodeRecord(CURSOR, seed, 10, -1.0, {"time": 1.0}, "success", 60)


def stand_in(spec: JobSpec, *, progress: Callable[[int, int], None] | None = None) -> JobResult:
    """Returns one episode per seed; seed 13 raises; seed 99 reports half done, then waits."""
    if 13 in spec.eval_seeds:
        raise RuntimeError("unlucky seed")
    if progress is not None:
        progress(1, 2)
    if 99 in spec.eval_seeds:
        time.sleep(5)
    return JobResult(None, None, 0, tuple(_episode(s) for s in spec.eval_seeds), 0.0, 0.0)


def test_what_crosses_the_ray_boundary_unpickles_without_the_training_stack() -> None:
    training = JobSpec(train=TrainSpec(CURSOR, {}, 1, 256), eval_seeds=(7, 8))
    report = JobSpec(train=None, env_id=CURSOR, eval_seeds=(9,), parent_model_id=3)
    outcome = TaskOutcome(
        1, JobResult(b"m", "h", 256, (_episode(7),), 1.0, 0.5), None, None, "host", None, 0, 1
    )
    blob = pickle.dumps((training, report, outcome))
    done = subprocess.run(
        [sys.executable, "-c", PROBE], input=blob, capture_output=True, cwd=ROOT, check=True
    )
    modules = set(json.loads(done.stdout))
    assert not {"torch", "stable_baselines3"} & modules


@pytest.fixture(scope="module")
def local_ray(ray_cluster: str) -> Iterator[None]:
    """This process joins the test session's one Ray cluster (`ray_cluster`)."""
    import ray

    started = init_ray(address=ray_cluster, num_cpus=2)
    yield
    if started:
        ray.shutdown()


@pytest.mark.slow  # Ray
def test_a_dispatcher_runs_the_function_it_is_given(local_ray: None) -> None:
    dispatcher = RayDispatcher(workers=2, job=stand_in)
    for key, seeds in ((1, (11,)), (2, (12, 14)), (3, (13,))):
        spec = JobSpec(train=None, env_id=CURSOR, eval_seeds=seeds, parent_model_id=key)
        dispatcher.submit(key, spec, None)
    outcomes: dict[int, TaskOutcome] = {}
    deadline = time.monotonic() + 120
    while dispatcher.in_flight and time.monotonic() < deadline:
        outcomes.update((o.key, o) for o in dispatcher.wait(1.0))
    assert sorted(outcomes) == [1, 2, 3]
    assert [e.seed for e in outcomes[2].result.episodes] == [12, 14]  # type: ignore[union-attr]
    assert outcomes[3].result is None and "unlucky seed" in (outcomes[3].error or "")


@pytest.mark.slow  # Ray
def test_progress_comes_from_the_board_without_waiting_for_it(local_ray: None) -> None:
    dispatcher = RayDispatcher(workers=1, job=stand_in)
    dispatcher.submit(
        7, JobSpec(train=None, env_id=CURSOR, eval_seeds=(99,), parent_model_id=1), None
    )
    seen: dict[int, tuple[int, int, float]] = {}
    deadline = time.monotonic() + 60
    while 7 not in seen and time.monotonic() < deadline:
        start = time.monotonic()
        seen = dispatcher.progress()
        assert time.monotonic() - start < 1.0  # no round trip to the board
        time.sleep(0.05)
    assert seen[7][:2] == (1, 2)
    while dispatcher.in_flight:
        dispatcher.wait(1.0)


@pytest.mark.parametrize(
    ("error", "lost"),
    [
        (ray.exceptions.LocalRayletDiedError(), True),
        (ray.exceptions.WorkerCrashedError(), False),
        (ray.exceptions.NodeDiedError("a worker node"), False),
    ],
    ids=["own raylet", "worker process", "other node"],
)
def test_only_the_loss_of_its_own_ray_stops_the_run_other_deaths_are_an_attempt(
    monkeypatch: pytest.MonkeyPatch, error: Exception, lost: bool
) -> None:
    """A task whose worker or node died for good is one failed attempt (the coordinator retries
    it); this process's own raylet dying is `RayLostError`, which interrupts the run: every
    task would fail alike and at once, spending every job's attempts."""

    def get(_: object) -> None:
        raise error

    monkeypatch.setattr(ray, "get", get)
    if lost:
        with pytest.raises(RayLostError, match="LocalRayletDiedError"):
            _outcome(object(), 7)  # type: ignore[arg-type]
    else:
        outcome = _outcome(object(), 7)  # type: ignore[arg-type]
        assert outcome.key == 7 and outcome.result is None
        assert outcome.error is not None and type(error).__name__ in outcome.error

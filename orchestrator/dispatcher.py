"""The Ray edge of a run: where the coordinator's jobs become Ray tasks.

`workers.training.run_job` is a plain function; here it is wrapped so that a task returns a
`TaskOutcome` (the result, or the error with its traceback) and decorated with `ray.remote`.
The training stack is imported by the task that trains, not by this module: the progress board's
process, and a task that runs another plain function (`RayDispatcher(job=...)`, the synthetic
jobs of `bench/synthetic.py`), load no torch.
Shared data (a parent model that S candidates warm-start from) is `ray.put` once. Ray is imported
here and, for sweeps (one Tune trial per run), in `orchestrator.sweep`; nowhere else.
"""

from __future__ import annotations

import contextlib
import os
import socket
import time
import traceback
from collections.abc import Callable, Sequence
from typing import Any, Protocol

import ray
from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

from orchestrator.cluster import TOKEN_HOW, ClusterTokenError, RayLostError, check_address
from workers.logtail import LogTail
from workers.outcome import JobResult, TaskOutcome
from workers.specs import JobSpec

# Ray re-executes a task whose worker process or node died (a system failure) this many times;
# exceptions raised by training are not retried by Ray but by the coordinator (max_attempts),
# so that every attempt is counted in the database.
SYSTEM_RETRIES = 3
LOG_TAIL_LINES = 50  # of a failed task's output, stored with its traceback
RAY_ADDRESS_ENV = "RAY_ADDRESS"
"""Ray's own variable for the cluster to join (the CLI's `--address` reads it too)."""
SHARED_KEPT = 4  # models kept in the object store for jobs still to be submitted


class JobFunction(Protocol):
    """What a task runs: `workers.training.run_job`'s signature."""

    def __call__(
        self, spec: JobSpec, *, progress: Callable[[int, int], None] | None = None
    ) -> JobResult: ...


def execute_job(
    key: int,
    spec: JobSpec,
    parent: bytes | None,
    board: Any | None,
    job: JobFunction | None = None,
) -> TaskOutcome:
    """Run one job inside a Ray worker; exceptions become data (with the traceback).

    `job` is the plain function that runs it, `workers.training.run_job` when None."""
    if job is None:
        from workers.training import run_job

        job = run_job
    started = time.time()
    node_id = ray.get_runtime_context().get_node_id() if ray.is_initialized() else None
    host = socket.gethostname()
    if parent is not None:
        spec = spec.with_parent(parent)

    def report(done: int, total: int) -> None:
        if board is not None:
            board.report.remote(key, done, total)

    tail = LogTail(lines=LOG_TAIL_LINES)
    try:
        with tail.capturing():
            result = job(spec, progress=report)
    except Exception as exc:
        return TaskOutcome(
            key,
            None,
            f"{type(exc).__name__}: {exc}",
            traceback.format_exc(),
            host,
            node_id,
            started,
            time.time(),
            tail.text(),
        )
    return TaskOutcome(key, result, None, None, host, node_id, started, time.time())


class ProgressBoard:
    """A tiny actor the tasks report their timesteps to; the coordinator polls it."""

    def __init__(self) -> None:
        self._progress: dict[int, tuple[int, int, float]] = {}

    def report(self, key: int, done: int, total: int) -> None:
        self._progress[key] = (done, total, time.time())

    def snapshot(self) -> dict[int, tuple[int, int, float]]:
        return dict(self._progress)

    def forget(self, keys: Sequence[int]) -> None:
        for key in keys:
            self._progress.pop(key, None)


def _outcome(ref: ray.ObjectRef, key: int) -> TaskOutcome:
    """One task's outcome, or the error of its process or node dying for good; `RayLostError`
    when this process's own raylet died (every task would fail alike, and at once)."""
    try:
        outcome: TaskOutcome = ray.get(ref)
    except ray.exceptions.LocalRayletDiedError as exc:
        raise RayLostError(f"{type(exc).__name__}: {exc}") from exc
    except ray.exceptions.RayError as exc:
        now = time.time()
        return TaskOutcome(key, None, f"{type(exc).__name__}: {exc}", str(exc), "", None, now, now)
    return outcome


def init_ray(*, address: str | None, num_cpus: int) -> bool:
    """Connect to the cluster at `address` (default `$RAY_ADDRESS`), or start a local Ray of
    this process's own with `num_cpus` CPUs; nothing when Ray is initialised already (inside a
    Tune trial). Returns whether it initialised Ray.

    Without an address the local Ray is always a new one (`address="local"`): a bare
    `ray.init()` would instead join a cluster that `ray start --head` left running on this
    machine, and refuse `num_cpus` there."""
    if ray.is_initialized():
        return False
    address = address or os.environ.get(RAY_ADDRESS_ENV) or None
    if address:
        check_address(address)
        try:
            ray.init(address=address, log_to_driver=False)
        except ray.exceptions.AuthenticationError as err:
            raise ClusterTokenError(
                f"the Ray cluster at {address} refused this machine's token ({err}): " + TOKEN_HOW
            ) from None
    else:
        ray.init(address="local", num_cpus=num_cpus, include_dashboard=False, log_to_driver=False)
    return True


class RayDispatcher:
    """Submits jobs to Ray (local or a cluster) and hands back outcomes as they finish."""

    def __init__(
        self, *, workers: int, address: str | None = None, job: JobFunction | None = None
    ) -> None:
        """`job`: the plain function every task runs (default `workers.training.run_job`; the
        benchmarks of orchestration cost pass `bench/synthetic.py`'s)."""
        self.workers = workers
        self._job = job
        init_ray(address=address, num_cpus=workers)
        # DEFAULT: never inherit a caller's placement group (a Tune trial's holds no training CPU).
        # Built once: `.options` per call showed in the coordinator's profile (docs/BENCHMARKS.md).
        self._execute = ray.remote(num_cpus=1, max_retries=SYSTEM_RETRIES)(execute_job).options(
            scheduling_strategy="DEFAULT"
        )
        # The board lives on the coordinator's node, so that losing a worker node keeps it.
        here = NodeAffinitySchedulingStrategy(ray.get_runtime_context().get_node_id(), soft=True)
        board = ray.remote(num_cpus=0)(ProgressBoard).options(scheduling_strategy=here)
        self._board: Any = board.remote()
        self._refs: dict[ray.ObjectRef, int] = {}
        self._shared: dict[int, ray.ObjectRef] = {}
        self._asked: ray.ObjectRef | None = None  # the board's snapshot, asked for
        self._snapshot: dict[int, tuple[int, int, float]] = {}

    def share(self, model_id: int, data: bytes) -> ray.ObjectRef:
        """`ray.put` a model once for all the jobs that start from it or evaluate it.

        An iteration's candidates share one parent, and report jobs each evaluate one model in
        between: the few most recent stay put, older ones are dropped so that Ray frees them
        from the object store."""
        if model_id not in self._shared:
            while len(self._shared) >= SHARED_KEPT:
                self._shared.pop(next(iter(self._shared)))
            self._shared[model_id] = ray.put(data)
        return self._shared[model_id]

    def submit(self, key: int, spec: JobSpec, parent: object | None) -> str:
        """Start `spec` as a task; `parent` is a handle from `share` (or None)."""
        if parent is not None and not isinstance(parent, ray.ObjectRef):
            raise TypeError(f"parent: a handle from `share`, not {type(parent).__name__}")
        ref = self._execute.remote(key, spec, parent, self._board, self._job)
        self._refs[ref] = key
        return ref.hex()

    @property
    def in_flight(self) -> int:
        return len(self._refs)

    def wait(self, timeout: float) -> list[TaskOutcome]:
        """Outcomes of the tasks that finished within `timeout`, in finishing order."""
        if not self._refs:
            return []
        ready, rest = ray.wait(list(self._refs), num_returns=1, timeout=timeout)
        if ready and rest:
            more, _ = ray.wait(rest, num_returns=len(rest), timeout=0)
            ready += more
        keys = [self._refs.pop(ref) for ref in ready]
        if not keys:
            return []
        self._board.forget.remote(keys)
        try:  # one call for all, not a call and a message per result (the profile of BENCHMARKS.md)
            outcomes: list[TaskOutcome] = ray.get(ready)
        except ray.exceptions.RayError:
            return [_outcome(ref, key) for ref, key in zip(ready, keys, strict=True)]
        return outcomes

    def progress(self) -> dict[int, tuple[int, int, float]]:
        """Timesteps of the running tasks as the board last answered, without waiting for it:
        it is asked again once it has answered (waiting for it was a large share of the
        coordinator's time at 64 workers: docs/BENCHMARKS.md). Empty until its first answer and
        while it is unreachable: progress bars are a convenience, losing them must never stop
        or slow a run."""
        if self._asked is None:
            self._asked = self._board.snapshot.remote()
        answered, _ = ray.wait([self._asked], timeout=0)
        if answered:
            try:
                self._snapshot = ray.get(self._asked)
            except ray.exceptions.RayError:
                self._snapshot = {}
            self._asked = self._board.snapshot.remote()
        return self._snapshot

    def cancel_all(self) -> Sequence[int]:
        keys = list(self._refs.values())
        for ref in self._refs:
            # Its Ray may be gone (`RayLostError`): then nothing runs to cancel.
            with contextlib.suppress(ray.exceptions.RayError):
                ray.cancel(ref, force=True)
        self._refs.clear()
        return keys

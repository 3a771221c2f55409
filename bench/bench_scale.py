"""Orchestration cost at scale: the synthetic job stream through the real coordinator.

The tasks are `bench/synthetic.py`'s: they sleep for the task time and return a plausible
result (an artifact of a trained model's size, M = 10 BipedalWalker episodes); everything from
submission to the stored result and the MinSub update is the real code path (`Coordinator`,
`JobRunner`, `RayDispatcher`, the database). No training happens: the figures isolate what
orchestration costs.

One local Ray with as many logical CPUs as the most workers asked for. `--runs` lists plans
`W,S,T,I`: W workers, S candidates per iteration of T seconds each, I iterations. For each
repeat and each plan (interleaved), a fresh database and one run, at most W tasks in flight.
Per iteration it prints the wall time over (sum of task times / W), the results per second, the
dispatch latency (from `_start` returning to the task's start in its worker), the latency from
a task's end (its worker's clock, `jobs.worker_finished_at`) to its result committed, the
coordinator's time per result (`JobRunner._store`: one transaction for the outcomes of one wait,
shared between them) and per submission (`JobRunner._start`, with its share of the transaction
that marks a batch of submissions running; the reuse lookup, one query per batch, is outside
it), timed by wrappers set here, and the coordinator thread's CPU time per result. "slowdown" is
how much slower a fixed piece of Python (`reference_work`) runs on the coordinator's thread at
every 5th poll of the run than it ran in this process before Ray started (its median over the
run); "at idle speed" divides the CPU per result by it, an estimate of what the coordinator's
code costs without the load that the benchmark's own workers (and the rest of the machine) add.

    python bench/bench_scale.py --runs 2,2,20,2 16,16,20,2 64,64,20,2 --repeats 3
    python bench/bench_scale.py --runs 2,1024,0.001,1 16,1024,0.001,1 64,1024,2,1 \
        64,1024,0.001,1 --repeats 3 --profile /tmp/saturated.prof  # 1 ms: the coordinator's rate
    python bench/bench_scale.py --runs ... --db postgresql://user@host:port/postgres

`--coordinator-core C` gives the coordinator core C of its own, as a cluster's head node would
(Ray's daemons and the task processes, started from here, get every other core; move any other
load off core C with `taskset` while it runs): its CPU per result then shows what its code costs,
not what sharing a core with W task processes adds. Linux only.

`--in-process B` runs without Ray: the tasks run in the coordinator's own thread, B of them at
each wait (`InProcessDispatcher`), and their CPU is left out of the coordinator's. What remains
is the coordinator's code alone, outcomes arriving B at a time, with no task process beside it:
the wall-time columns (ratio, latency, dispatch) then mean nothing. The Ray runs print how many
outcomes a wait brought ("outcomes/wait", the median over the run), the B that matches them.

`--profile` runs the last plan once more under cProfile (not counted) and prints its top entries.
`--db` names a PostgreSQL server (a database `bench_scale_<pid>_<n>` is created for each run and
dropped after); without it each run gets a fresh SQLite file in a temporary folder.
"""

from __future__ import annotations

import argparse
import cProfile
import itertools
import os
import pstats
import shutil
import statistics
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import ray
from bench_overhead import IterationTime, iteration_times
from sqlalchemy import Engine, make_url, text
from synthetic import STEPS_PER_SECOND, artifact, make_template, synthetic_job

from db.engine import make_engine
from db.open import open_writable
from db.states import RunState
from orchestrator.artifacts import read_artifact, write_artifact
from orchestrator.config import ExperimentConfig
from orchestrator.coordinator import Coordinator, create_run
from orchestrator.dispatcher import RayDispatcher, execute_job, init_ray
from orchestrator.jobs import Dispatcher
from orchestrator.loading import build_config
from workers.outcome import TaskOutcome


def synthetic_config(*, candidates: int, task_seconds: float, iterations: int) -> ExperimentConfig:
    """The paper preset (BipedalWalker, M = 10 selection episodes, trajectory demonstrations,
    4 novices) with `candidates` per iteration of `task_seconds` each, and what keeps the stream
    to its candidates: no per-iteration reports, a 10-episode final report, novices of 1 s, no
    early stop. No warm start: a warm-started spec is validated on the worker against its
    parent's metadata and SB3's hyperparameters, which would load the training stack into every
    task process. Left out with it: per iteration, reading the parent's artifact and checking
    its hash (`verify_seconds` times it), and one `ray.put` of it."""
    return build_config(
        preset="paper",
        overrides={
            "name": f"synthetic-{candidates}x{task_seconds:g}s",
            "candidates": candidates,
            "min_candidates": 1,
            "iterations": iterations,
            "candidate_timesteps": max(1, round(task_seconds * STEPS_PER_SECOND)),
            "warm_start": False,
            "report_episodes": 0,
            "final_report_episodes": 10,
            "patience": iterations + 1,
            "pool": {"timesteps": STEPS_PER_SECOND},
        },
    )


@dataclass(frozen=True)
class Stage:
    cpu: float
    """the coordinator thread's CPU seconds (`time.thread_time`): what load inflates least"""
    results: int
    """outcomes stored"""


@dataclass
class Timings:
    """What the wrappers saw during one run, per job id where there is one."""

    seconds: dict[str, dict[int, float]] = field(default_factory=dict)
    """`_store`, `_start`: job id -> seconds inside (its last call)"""
    latency: dict[int, float] = field(default_factory=dict)
    """job id -> seconds from its task's end to its result committed"""
    dispatch: dict[int, float] = field(default_factory=dict)
    """job id -> seconds from its submission (`_start` returned) to its task's start"""
    submitted: dict[int, float] = field(default_factory=dict)
    update: list[float] = field(default_factory=list)
    """seconds inside each `_apply_update`"""
    stages: list[Stage] = field(default_factory=list)
    """each `JobRunner.run` call, in order: the pool, then one per iteration, then the end"""
    reference: list[float] = field(default_factory=list)
    """thread CPU seconds of each `reference_work` run on the coordinator's thread meanwhile"""
    tasks: list[float] = field(default_factory=list)
    """thread CPU seconds of each task run on the coordinator's thread (`InProcessDispatcher`)"""
    batches: list[int] = field(default_factory=list)
    """outcomes per `_store` call (per wait)"""

    def wrap(self, runner: Any) -> None:
        """Time `runner`'s `_start` (a reuse or a submission) per job, with its share of the
        transaction that marks its batch's submissions running, its `_store` per result (its
        share of the transaction that stores one wait's outcomes), and each `run` (a stage)."""
        start: Callable[..., str | None] = runner._start
        started: Callable[[Sequence[tuple[Any, str]]], None] = runner.writer.started
        store: Callable[[Sequence[TaskOutcome], set[int]], None] = runner._store
        run: Callable[..., None] = runner.run
        heartbeat: Callable[[], None] = runner.heartbeat
        polls = itertools.count()
        self.seconds["_start"], self.seconds["_store"] = {}, {}

        def timed_start(job: Any, *args: Any) -> str | None:
            began = time.perf_counter()
            task_id = start(job, *args)
            self.seconds["_start"][job.job_id] = time.perf_counter() - began
            if task_id is not None:
                self.submitted[job.job_id] = time.time()
            return task_id

        def timed_started(submitted: Sequence[tuple[Any, str]]) -> None:
            began = time.perf_counter()
            started(submitted)
            share = (time.perf_counter() - began) / len(submitted)
            for job, _ in submitted:
                self.seconds["_start"][job.job_id] += share

        def timed_store(outcomes: Sequence[TaskOutcome], waiting: set[int]) -> None:
            began = time.perf_counter()
            store(outcomes, waiting)
            share, now = (time.perf_counter() - began) / len(outcomes), time.time()
            self.batches.append(len(outcomes))
            for outcome in outcomes:
                self.seconds["_store"][outcome.key] = share
                self.latency[outcome.key] = now - outcome.finished_at
                self.dispatch[outcome.key] = outcome.started_at - self.submitted[outcome.key]

        def timed_run(*args: Any, **kwargs: Any) -> None:
            cpu, stored = time.thread_time(), len(self.latency)
            aside = sum(self.reference) + sum(self.tasks)
            run(*args, **kwargs)
            spent = time.thread_time() - cpu - (sum(self.reference) + sum(self.tasks) - aside)
            self.stages.append(Stage(spent, len(self.latency) - stored))

        def referenced_heartbeat() -> None:
            heartbeat()
            if next(polls) % REFERENCE_EVERY == 0:
                self.reference.append(reference_cpu(1))

        runner._start, runner._store, runner.run = timed_start, timed_store, timed_run
        runner.heartbeat = referenced_heartbeat
        runner.writer.started = timed_started

    def wrap_update(self, coordinator: Any) -> None:
        apply: Callable[..., None] = coordinator._apply_update

        def timed(*args: Any) -> None:
            start = time.perf_counter()
            apply(*args)
            self.update.append(time.perf_counter() - start)

        coordinator._apply_update = timed


REFERENCE_EVERY = 5
"""`reference_work` runs on the coordinator's thread at every 5th poll of a timed run."""


def reference_work() -> int:
    """A fixed piece of pure-Python work (dicts, tuples, a sort: about 0.2 ms on this machine's
    idle core), timed on the coordinator's thread during a run and alone before Ray starts: the
    ratio is how much the run's load slows the coordinator's own code down."""
    rows = [{"id": i, "key": (i * 7919) % 2003, "name": f"job-{i}"} for i in range(400)]
    return len(sorted(rows, key=lambda r: (r["key"], r["name"])))


def reference_cpu(repeats: int) -> float:
    """Median thread CPU seconds of `reference_work` over `repeats` runs."""
    times = []
    for _ in range(repeats):
        began = time.thread_time()
        reference_work()
        times.append(time.thread_time() - began)
    return statistics.median(times)


class Barrier:
    """A counter the warm-up tasks wait on (a Ray actor)."""

    def __init__(self) -> None:
        self.arrived = 0

    def arrive(self) -> int:
        self.arrived += 1
        return self.arrived

    def count(self) -> int:
        return self.arrived


def start_workers(n: int) -> None:
    """Start `n` worker processes at once and import the task's modules in each (Ray starts a
    few processes at a time: without this the first runs would time worker start-up)."""

    def arrive(barrier: Any) -> None:
        import synthetic  # noqa: F401

        import orchestrator.dispatcher  # noqa: F401  (what a synthetic task imports)

        ray.get(barrier.arrive.remote())
        while ray.get(barrier.count.remote()) < n:
            time.sleep(0.2)

    barrier = ray.remote(num_cpus=0)(Barrier).remote()
    ray.get([ray.remote(num_cpus=1)(arrive).remote(barrier) for _ in range(n)])


@contextmanager
def fresh_database(server: str | None, n: int) -> Iterator[str]:
    """A URL of an empty database: a new SQLite file, or a new database on `server`."""
    if server is None:
        folder = tempfile.mkdtemp(prefix="bench-scale-db-")
        try:
            yield f"sqlite:///{folder}/minsub.db"
        finally:
            shutil.rmtree(folder, ignore_errors=True)
        return
    name = f"bench_scale_{os.getpid()}_{n}"
    admin = make_engine(server).execution_options(isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(text(f"CREATE DATABASE {name}"))
    try:
        yield make_url(server).set(database=name).render_as_string(hide_password=False)
    finally:
        with admin.connect() as conn:
            conn.execute(text(f"DROP DATABASE {name} WITH (FORCE)"))
        admin.dispose()


class InProcessDispatcher:
    """The tasks run in the coordinator's thread, `batch` of them at each `wait` (no Ray, no
    task process): what the coordinator's own code costs per result with no process beside it
    on its core, outcomes arriving `batch` at a time. Each task's thread CPU goes to
    `Timings.tasks`, which the stage's CPU leaves out."""

    def __init__(self, workers: int, batch: int, timings: Timings) -> None:
        self.workers, self._batch, self._timings = workers, batch, timings
        self._queue: list[tuple[int, Any, Any]] = []

    @property
    def in_flight(self) -> int:
        return len(self._queue)

    def share(self, model_id: int, data: bytes) -> bytes:
        return data

    def submit(self, key: int, spec: Any, parent: Any) -> str:
        self._queue.append((key, spec, parent))
        return f"in-process-{key}"

    def wait(self, timeout: float) -> list[TaskOutcome]:
        ready, self._queue = self._queue[: self._batch], self._queue[self._batch :]
        outcomes = []
        for key, spec, parent in ready:
            began = time.thread_time()
            outcomes.append(execute_job(key, spec, parent, None, synthetic_job))
            self._timings.tasks.append(time.thread_time() - began)
        return outcomes

    def progress(self) -> dict[int, tuple[int, int, float]]:
        return {}

    def cancel_all(self) -> list[int]:
        keys = [key for key, _, _ in self._queue]
        self._queue.clear()
        return keys


@dataclass(frozen=True)
class Measured:
    timings: Timings
    times: list[IterationTime]
    candidates: dict[int, list[int]]
    """iteration -> its candidate jobs' ids"""


def one_run(
    server: str | None,
    n: int,
    plan: Plan,
    profile: cProfile.Profile | None = None,
    batch: int | None = None,
) -> Measured:
    """Create and drive one run of `plan` on a fresh database (number `n`); what it took. With
    `batch`, the tasks run in this thread (`InProcessDispatcher`), not on Ray."""
    config = synthetic_config(
        candidates=plan.candidates,
        task_seconds=plan.task_seconds,
        iterations=plan.iterations,
    )
    storage = Path(tempfile.mkdtemp(prefix="bench-scale-runs-"))
    with fresh_database(server, n) as url:
        engine = open_writable(url)
        try:
            run_id = create_run(engine, config, storage_root=storage)
            timings = Timings()
            dispatcher: Dispatcher = (
                RayDispatcher(workers=plan.workers, job=synthetic_job)
                if batch is None
                else InProcessDispatcher(plan.workers, batch, timings)
            )
            coordinator = Coordinator(engine, run_id, storage_root=storage, dispatcher=dispatcher)
            timings.wrap(coordinator.jobs)
            timings.wrap_update(coordinator)
            if profile is not None:
                profile.enable()
            state = coordinator.drive()
            if profile is not None:
                profile.disable()
            if state != RunState.DONE:
                raise RuntimeError(f"run {run_id} ended {state}")
            with engine.connect() as conn:
                times = iteration_times(conn, run_id)
            return Measured(timings, times, candidate_ids(engine, run_id))
        finally:
            engine.dispose()
            shutil.rmtree(storage, ignore_errors=True)


def candidate_ids(engine: Engine, run_id: int) -> dict[int, list[int]]:
    """iteration -> its candidate jobs' ids"""
    with engine.connect() as conn:
        rows = conn.execute(
            text("SELECT iteration, id FROM jobs WHERE run_id = :r AND kind = 'candidate'"),
            {"r": run_id},
        ).all()
    ids: dict[int, list[int]] = {}
    for iteration, job_id in rows:
        ids.setdefault(iteration, []).append(job_id)
    return ids


def verify_seconds(folder: Path, repeats: int = 20) -> float:
    """Median time of `read_artifact` with its hash check on one artifact: what a warm start
    adds to the first submission from each parent (`JobRunner._shared`; left out of the runs
    here: no warm start)."""
    data, digest = artifact(0)
    path = write_artifact(folder, data, digest)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        read_artifact(path, digest)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def quantile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


@dataclass(frozen=True)
class Plan:
    """One kind of run: W workers, S candidates per iteration of T seconds, I iterations."""

    workers: int
    candidates: int
    task_seconds: float
    iterations: int

    @classmethod
    def parse(cls, text: str) -> Plan:
        w, s, t, i = text.split(",")
        return cls(int(w), int(s), float(t), int(i))


def pin_process(cores: set[int]) -> None:
    """Every thread of this process onto `cores` (`sched_setaffinity(0, ...)` moves only the
    calling thread; Ray's driver runs threads of its own)."""
    for task in os.listdir("/proc/self/task"):
        with suppress(ProcessLookupError):  # a thread that has ended since
            os.sched_setaffinity(int(task), cores)


def prepare(db: str | None, workers: int, batch: int | None) -> tuple[str, Path]:
    """The template artifact, a local Ray of `workers` logical CPUs with its task processes
    started (none with `batch`: the tasks run in this thread), and one untimed run through every
    code path; returns the database's backend and the template's folder (to remove at the end)."""
    template = Path(tempfile.mkdtemp(prefix="bench-scale-template-"))
    make_template(template)  # before Ray starts: its workers inherit where it is
    if batch is None:
        init_ray(address=None, num_cpus=workers)
        start_workers(workers)
    one_run(db, 0, Plan(workers, workers, 1.0, 1), batch=batch)
    return ("sqlite" if db is None else make_url(db).get_backend_name()), template


def print_header(header: str) -> None:
    """A Markdown table's header, right-aligned columns."""
    print(header)
    print("|--:" * (header.count("|") - 1) + "|")


def arguments() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--runs", type=Plan.parse, nargs="+", required=True, help="W,S,T,I (see above)"
    )
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--db", default=None, help="a PostgreSQL server URL; default SQLite")
    parser.add_argument("--profile", type=Path, default=None, help="cProfile the last run here")
    parser.add_argument(
        "--coordinator-core", type=int, default=None, help="a core of its own for the coordinator"
    )
    parser.add_argument(
        "--in-process",
        type=int,
        default=None,
        metavar="B",
        help="no Ray: the tasks run in the coordinator's thread, B outcomes per wait",
    )
    args = parser.parse_args()
    core = args.coordinator_core
    if core is not None and (
        core not in os.sched_getaffinity(0) or len(os.sched_getaffinity(0)) < 2
    ):
        parser.error(f"--coordinator-core {core}: not one of several cores this process has")
    return args


def start(
    db: str | None, workers: int, core: int | None, batch: int | None
) -> tuple[float, str, Path, str]:
    """The idle speed of `reference_work`, then `prepare`: with `core`, the first on that core,
    Ray started from the other cores (its processes inherit them), and this process back on
    `core`. Returns the idle CPU, the backend, the template's folder and how it is placed."""
    others = os.sched_getaffinity(0) - {core} if core is not None else set()
    if core is not None:
        pin_process({core})
    idle = reference_cpu(500)  # before Ray and its workers start
    if core is not None:
        pin_process(others)
    backend, template = prepare(db, workers, batch)
    if core is None:
        return idle, backend, template, ""
    pin_process({core})
    return idle, backend, template, f"; coordinator on core {core}, Ray on {sorted(others)}"


def report_run(
    plan: Plan,
    repeat: int,
    load: float,
    measured: Measured,
    idle: float,
    summary: dict[str, list[float]],
) -> None:
    """Print one run's rows (one per iteration) and add its figures to `summary`."""
    timings, times, jobs = measured.timings, measured.times, measured.candidates
    update = statistics.median(timings.update)
    slowdown = statistics.median(timings.reference) / idle
    for it in times:
        ratio = it.ratio(plan.workers)
        assert ratio is not None, "a synthetic run reuses nothing"
        ids = jobs[it.index]
        latency = [1000 * timings.latency[j] for j in ids]
        dispatch = statistics.median(1000 * timings.dispatch[j] for j in ids)
        store = statistics.median(1000 * timings.seconds["_store"][j] for j in ids)
        submit = statistics.median(1000 * timings.seconds["_start"][j] for j in ids)
        stage = timings.stages[1 + it.index]  # after the pool's
        cpu = 1000 * stage.cpu / stage.results
        rate = len(ids) / it.wall
        for key, value in (
            ("ratio", ratio),
            ("results/s", rate),
            ("latency ms", statistics.median(latency)),
            ("dispatch ms", dispatch),
            ("store ms", store),
            ("submit ms", submit),
            ("CPU ms/result", cpu),
            ("outcomes/wait", statistics.median(timings.batches)),
            ("slowdown", slowdown),
            ("CPU ms/result at idle speed", cpu / slowdown),
            ("load", load),
        ):
            summary.setdefault(key, []).append(value)
        print(
            f"| {plan.workers} | {plan.candidates} | {plan.task_seconds:g} | {repeat} | "
            f"{it.index} | {load:.1f} | {it.wall:.2f} | {ratio:.4f} | {rate:.1f} | "
            f"{dispatch:.1f} | "
            f"{statistics.median(latency):.1f} [{quantile(latency, 0.9):.1f}] | "
            f"{store:.2f} | {submit:.2f} | {cpu:.2f} | {update:.3f} | {slowdown:.2f} | "
            f"{cpu / slowdown:.2f} |"
        )


def main() -> None:
    args = arguments()
    plans: list[Plan] = args.runs
    most = max(p.workers for p in plans)
    batch: int | None = args.in_process
    idle, backend, template, placed = start(args.db, most, args.coordinator_core, batch)
    if batch is not None:
        placed += f"; no Ray: tasks in the coordinator's thread, {batch} outcomes per wait"
    print(f"{backend}; {most} logical CPUs; load before {os.getloadavg()[0]:.2f}{placed}")
    print_header(
        "| W | S | T s | repeat | it | load | wall s | ratio | results/s "
        "| dispatch ms med | latency ms med [p90] | store ms med | submit ms med | CPU ms/result "
        "| update s | slowdown | CPU ms/result at idle speed |"
    )
    summary: dict[Plan, dict[str, list[float]]] = {}
    runs = [(r, plan) for r in range(args.repeats) for plan in plans]
    for n, (repeat, plan) in enumerate(runs, start=1):
        load = os.getloadavg()[0]
        measured = one_run(args.db, n, plan, batch=batch)
        report_run(plan, repeat, load, measured, idle, summary.setdefault(plan, {}))
    if args.profile is not None:  # one more run of the last plan, profiled, not counted
        profile = cProfile.Profile()
        one_run(args.db, len(runs) + 1, plans[-1], profile, batch)
        profile.dump_stats(args.profile)
        print(f"\nprofile of one more run of the last plan: {args.profile}")
        pstats.Stats(profile).sort_stats("tottime").print_stats(25)
    print(f"\nload after {os.getloadavg()[0]:.2f}")
    print(f"a warm start's parent read and verified: {1000 * verify_seconds(template):.1f} ms")
    ray.shutdown()
    shutil.rmtree(template, ignore_errors=True)
    print("\nmedians over repeats and iterations:")
    for plan, figures in summary.items():
        text = ", ".join(f"{k} {statistics.median(v):.4g}" for k, v in figures.items())
        print(f"W={plan.workers} S={plan.candidates} T={plan.task_seconds:g}: {text}")


if __name__ == "__main__":
    main()

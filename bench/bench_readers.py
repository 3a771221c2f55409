"""Readers under load: the synthetic job stream of bench_scale.py, with and without reader
processes that poll the run being written, each `minsub-orch status RUN --json` and
`minsub-orch sql QUERY` in turn, as fresh processes, for the whole run (bench/readers.py).

For each repeat, one run without readers and one with them, in alternating order, each on a
fresh database (bench_scale's `one_run`). Per run it prints the drive's wall time, the reader
invocations (all, and those that ran entirely while the run was being driven) and their median
wall time, the failed ones (a nonzero exit, or "database is locked" in the output), the
coordinator's time per result as bench_scale measures it (`JobRunner._store` per result and
`_start` per submission, medians; the coordinator thread's CPU per result over the
candidate stages, which includes the polls between results, and inside `_store` and `_fill`
alone over the run) and the iterations' overhead ratio; at the end, the medians and the ratio
with readers to without.

    python bench/bench_readers.py --plan 16,64,1,4 --readers 8 --repeats 3
    python bench/bench_readers.py ... --db postgresql://user@host:port/postgres

`--plan W,S,T,I` as bench_scale's `--runs`; `--db` a PostgreSQL server (default SQLite).
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar

import bench_scale
import ray
from bench_scale import Measured, Plan, one_run, prepare, print_header
from readers import JOBS_QUERY, Readers, Reading

from db.states import RunState
from orchestrator.coordinator import Coordinator


class ReadCoordinator(Coordinator):
    """A coordinator whose `drive` runs with `readers` reader processes on its run; what they
    did, when the drive began and ended, and its thread's CPU time inside the per-result calls
    are left in the class attributes."""

    readers: ClassVar[int] = 0
    readings: ClassVar[list[Reading]] = []
    drove: ClassVar[tuple[float, float]] = (0.0, 0.0)
    work: ClassVar[dict[str, float]] = {}
    """`_store` (a wait's outcomes), `_fill` (a batch of reuses and submissions, with the
    transaction that marks them running) -> CPU seconds inside, over the drive"""

    def drive(self) -> RunState:
        ReadCoordinator.work = dict.fromkeys(("_store", "_fill"), 0.0)
        for name in ReadCoordinator.work:
            self._time_work(name)
        url = self.engine.url.render_as_string(hide_password=False)
        folder = Path(tempfile.mkdtemp(prefix="bench-readers-"))
        try:
            with Readers(
                url, self.run_id, JOBS_QUERY, count=self.readers, folder=folder
            ) as readers:
                began = time.time()
                state = super().drive()
                ReadCoordinator.drove = (began, time.time())
            ReadCoordinator.readings = readers.readings()
        finally:
            shutil.rmtree(folder, ignore_errors=True)
        return state

    def _time_work(self, name: str) -> None:
        """The thread's CPU inside each call of `self.jobs.<name>`, without the polls between
        results: the stage's CPU per result (bench_scale's) grows with the drive's wall time,
        which the readers stretch."""
        inner: Callable[..., Any] = getattr(self.jobs, name)

        def timed(*args: Any) -> Any:
            cpu = time.thread_time()
            try:
                return inner(*args)
            finally:
                ReadCoordinator.work[name] += time.thread_time() - cpu

        setattr(self.jobs, name, timed)


def costs(measured: Measured, plan: Plan) -> dict[str, float]:
    """bench_scale's per-result figures over the candidate stages, medians over the jobs."""
    timings, candidates = measured.timings, measured.candidates
    ids = [j for it in sorted(candidates) for j in candidates[it]]
    seconds = timings.seconds
    stages = timings.stages[1 : 1 + plan.iterations]  # after the pool's
    store = statistics.median(1000 * seconds["_store"][j] for j in ids)
    submit = statistics.median(1000 * seconds["_start"][j] for j in ids)
    ratios = [it.ratio(plan.workers) for it in measured.times]
    work = ReadCoordinator.work
    return {
        "store ms": store,
        "submit ms": submit,
        "wall ms/result": store + submit,
        "CPU ms/result": 1000 * sum(s.cpu for s in stages) / sum(s.results for s in stages),
        "calls CPU ms/result": 1000 * sum(work.values()) / len(timings.seconds["_store"]),
        "ratio": statistics.median(r for r in ratios if r is not None),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plan", type=Plan.parse, default=Plan(16, 64, 1.0, 4))
    parser.add_argument("--readers", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--db", default=None, help="a PostgreSQL server URL; default SQLite")
    args = parser.parse_args()
    plan: Plan = args.plan
    bench_scale.Coordinator = ReadCoordinator  # type: ignore[misc]  # what one_run drives
    backend, template = prepare(args.db, plan.workers)
    print(f"{backend}; plan {plan}; {args.readers} readers; load {os.getloadavg()[0]:.2f}")
    print_header(
        "| repeat | readers | load | drive s | invocations (during the run) | reader s med "
        "| failed | store ms | submit ms | wall ms/result | CPU ms/result "
        "| calls CPU ms/result | ratio |"
    )
    figures: dict[int, dict[str, list[float]]] = {0: {}, args.readers: {}}
    failures: list[Reading] = []
    n = 0
    for repeat in range(args.repeats):
        order = (0, args.readers) if repeat % 2 == 0 else (args.readers, 0)
        for readers in order:
            n += 1
            ReadCoordinator.readers, ReadCoordinator.readings = readers, []
            load = os.getloadavg()[0]
            measured = one_run(args.db, n, plan)
            began, ended = ReadCoordinator.drove
            readings = ReadCoordinator.readings
            during = [r for r in readings if r.started >= began and r.finished <= ended]
            failed = [r for r in readings if r.failed]
            failures += failed
            latency = statistics.median(r.finished - r.started for r in readings) if readings else 0
            run = costs(measured, plan)
            for key, value in run.items():
                figures[readers].setdefault(key, []).append(value)
            print(
                f"| {repeat} | {readers} | {load:.1f} | {ended - began:.1f} "
                f"| {len(readings)} ({len(during)}) | {latency:.2f} "
                f"| {len(failed)} | {run['store ms']:.2f} | {run['submit ms']:.2f} "
                f"| {run['wall ms/result']:.2f} | {run['CPU ms/result']:.2f} "
                f"| {run['calls CPU ms/result']:.2f} | {run['ratio']:.4f} |"
            )
    print(f"\nload after {os.getloadavg()[0]:.2f}")
    ray.shutdown()
    shutil.rmtree(template, ignore_errors=True)
    for reading in failures[:5]:
        print(f"failed: reader {reading.reader} {reading.command}: {reading.error}")
    print("\nmedians over the repeats:")
    without, with_ = figures[0], figures[args.readers]
    for key in without:
        before, after = statistics.median(without[key]), statistics.median(with_[key])
        print(f"{key}: without {before:.4g}, with {after:.4g}, ratio {after / before:.3f}")


if __name__ == "__main__":
    main()

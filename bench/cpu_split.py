"""Where the coordinator's CPU per result goes, without a profiler: the thread CPU spent inside
each wrapped function, summed over one synthetic run of `bench_scale` (a profiler multiplies
SQLAlchemy's Python share several times; these sums nest, e.g. `store` holds
`_store_new_models`), the session commits, and the driver's own time in every statement ("sql
cursor").

    python bench/cpu_split.py 16,1024,0.001,1 3    # plan W,S,T,I and repeats (docs/BENCHMARKS.md)
"""

from __future__ import annotations

import collections
import functools
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

import bench_scale
from sqlalchemy import event
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session

import db.repository as repository
import orchestrator.dispatcher as dispatcher
import orchestrator.features as features
import orchestrator.jobs as jobs
import orchestrator.outcomes as outcomes

cpu: collections.Counter[str] = collections.Counter()

WRAPPED: list[tuple[Any, str]] = [
    (dispatcher.RayDispatcher, "submit"),
    (dispatcher.RayDispatcher, "wait"),
    (outcomes.OutcomeWriter, "store"),
    (outcomes.OutcomeWriter, "started"),
    (outcomes.OutcomeWriter, "reusable"),
    (outcomes, "_written_artifact"),
    (outcomes, "_store_new_models"),
    (outcomes.lifecycle, "start_jobs"),
    (outcomes.lifecycle, "settle_jobs"),
    (repository, "add_model_episodes"),
    (features.FeatureStore, "description"),
    (jobs.JobRunner, "_start"),
    (jobs.JobRunner, "_fill"),
    (jobs.JobRunner, "run"),
    (Session, "commit"),
]
"""(owner, name): the functions whose thread CPU is summed."""


def wrap(owner: Any, name: str) -> None:
    fn: Callable[..., Any] = getattr(owner, name)

    @functools.wraps(fn)
    def timed(*args: Any, **kwargs: Any) -> Any:
        began = time.thread_time()
        try:
            return fn(*args, **kwargs)
        finally:
            cpu[name] += time.thread_time() - began

    setattr(owner, name, timed)


_cursor_began: dict[int, float] = {}


@event.listens_for(Engine, "before_cursor_execute")
def _before(_conn: Any, cursor: Any, *_: Any) -> None:
    _cursor_began[id(cursor)] = time.thread_time()


@event.listens_for(Engine, "after_cursor_execute")
def _after(_conn: Any, cursor: Any, *_: Any) -> None:
    """ "sql cursor": the time the driver spends running every statement."""
    if (began := _cursor_began.pop(id(cursor), None)) is not None:
        cpu["sql cursor"] += time.thread_time() - began


def main() -> None:
    plan, repeats = bench_scale.Plan.parse(sys.argv[1]), int(sys.argv[2])
    for owner, name in WRAPPED:
        wrap(owner, name)
    bench_scale.prepare(None, plan.workers)
    totals = []
    for n in range(repeats):
        cpu.clear()
        began = time.thread_time()
        results = len(bench_scale.one_run(None, n + 1, plan).timings.latency)
        totals.append((time.thread_time() - began) / results * 1000)
        parts = sorted(cpu.items(), key=lambda kv: -kv[1])
        shares = ", ".join(f"{k} {v / results * 1000:.3f}" for k, v in parts)
        print(f"repeat {n}: {totals[-1]:.3f} ms/result | {shares}", flush=True)
    print(f"median {statistics.median(totals):.3f} ms/result over {repeats}")


if __name__ == "__main__":
    main()

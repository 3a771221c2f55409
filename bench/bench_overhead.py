"""Orchestration overhead of a finished run, from what its database recorded.

For each iteration: wall time (from the moment its jobs were scheduled, i.e. the previous
update's commit, to its own update's commit) divided by (sum of its tasks' in-worker times
/ workers). 1.0 means the coordinator, Ray and the database cost nothing on top of the trainings
themselves. The task time is what the worker measured (train + evaluate); everything else
(scheduling, shipping the parent model and the result, storing it, the update) is overhead.
Iterations whose candidates were all reused from earlier runs (`reuse_trainings`) trained
nothing and are left out; in the others a reused job counts as 0 s of task time.

    python bench/bench_overhead.py --db minsub.db --run 1 --workers 2
"""

from __future__ import annotations

import argparse
import statistics
from typing import NamedTuple

from sqlalchemy import Connection, select

from db.engine import make_readonly_engine
from db.models import Iteration, Job
from db.states import IterationState, JobKind, JobState


class IterationTime(NamedTuple):
    index: int
    wall: float
    """from its jobs' scheduling (the previous update's commit) to its own update's commit"""
    busy: float | None
    """its tasks' in-worker seconds, summed; None when every candidate was reused"""

    def ratio(self, workers: int) -> float | None:
        """wall / (busy / workers): 1.0 when orchestration costs nothing."""
        return None if self.busy is None else self.wall / (self.busy / workers)


def iteration_times(conn: Connection, run_id: int) -> list[IterationTime]:
    """Each updated iteration of `run_id`, in order."""
    times = []
    iterations = conn.execute(
        select(Iteration.index, Iteration.created_at, Iteration.updated_at)
        .where(Iteration.run_id == run_id, Iteration.state == IterationState.UPDATED)
        .order_by(Iteration.index)
    ).all()
    for index, created, updated in iterations:
        tasks = conn.execute(
            select(Job.train_seconds, Job.eval_seconds).where(
                Job.run_id == run_id,
                Job.kind == JobKind.CANDIDATE,
                Job.iteration == index,
                Job.state == JobState.DONE,
                Job.reused_job_id.is_(None),
            )
        ).all()
        busy = sum(t + e for t, e in tasks) if tasks else None
        times.append(IterationTime(index, (updated - created).total_seconds(), busy))
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--db", default="minsub.db")
    parser.add_argument("--run", type=int, default=1)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    engine = make_readonly_engine(args.db)
    with engine.connect() as conn:
        times = iteration_times(conn, args.run)
    print("| iteration | wall s | sum of task s | ratio |")
    print("|--:|--:|--:|--:|")
    ratios = []
    for it in times:
        ratio = it.ratio(args.workers)
        if it.busy is None or ratio is None:
            print(f"| {it.index} | reused | | |")
            continue
        ratios.append(ratio)
        print(f"| {it.index} | {it.wall:.1f} | {it.busy:.1f} | {ratio:.3f} |")
    print(f"\nmedian ratio {statistics.median(ratios):.3f} over {len(ratios)} iterations")


if __name__ == "__main__":
    main()

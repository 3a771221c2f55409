"""Wall time the held-out report jobs added to a finished run, from what its database recorded.

Report jobs (ALGORITHM.md section 7.1) run on the workers a stage's trainings leave free and may
run on into the next stage. What they cost the run's wall time is:

- the wait of each iteration's trainings for a worker a report still held: from the moment the
  iteration was scheduled (its row's `created_at`, the previous update's commit) to the start
  of its last candidate to start, beyond what the same wait is without reports (one
  submission's latency, measured on iteration 0, whose trainings no report can delay);
- the final held-out reports stage: from the last iteration's last stored candidate (its update
  follows at once; the iteration row's `updated_at` moves on when its report is written) to the
  run's end.

The rest of the report work overlapped trainings. Also printed: the workers' time spent in
report jobs, and that time over the run's wall time.

    python bench/bench_report_overhead.py --db minsub.db --run 1
"""

from __future__ import annotations

import argparse

from sqlalchemy import func, select

from db.engine import make_readonly_engine
from db.models import Iteration, Job, Run
from db.states import HELD_OUT_KINDS, IterationState, JobKind


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--db", default="minsub.db")
    parser.add_argument("--run", type=int, default=1)
    args = parser.parse_args()
    with make_readonly_engine(args.db).connect() as conn:
        created, finished = conn.execute(
            select(Run.created_at, Run.updated_at).where(Run.id == args.run)
        ).one()
        iterations = conn.execute(
            select(Iteration.index, Iteration.created_at)
            .where(Iteration.run_id == args.run, Iteration.state == IterationState.UPDATED)
            .order_by(Iteration.index)
        ).all()
        waits = {}
        last_stored = None
        for index, scheduled in iterations:
            last_start = conn.scalar(
                select(func.max(Job.started_at)).where(
                    Job.run_id == args.run,
                    Job.kind == JobKind.CANDIDATE,
                    Job.iteration == index,
                )
            )
            waits[index] = (last_start - scheduled).total_seconds()
            last_stored = conn.scalar(
                select(func.max(Job.finished_at)).where(
                    Job.run_id == args.run,
                    Job.kind == JobKind.CANDIDATE,
                    Job.iteration == index,
                )
            )
        report_seconds = conn.scalar(
            select(func.sum(Job.eval_seconds)).where(
                Job.run_id == args.run, Job.kind.in_(HELD_OUT_KINDS)
            )
        )
    wall = (finished - created).total_seconds()
    latency = waits[iterations[0].index]
    delayed = sum(max(0.0, w - latency) for w in waits.values())
    final_stage = (finished - last_stored).total_seconds() if last_stored else 0.0
    added = delayed + final_stage
    print("| iteration | wait of its last candidate for a worker, s |")
    print("|--:|--:|")
    for index, wait in waits.items():
        print(f"| {index} | {wait:.1f} |")
    print(f"\nrun wall time {wall:.1f} s; workers' time in report jobs {report_seconds or 0:.1f} s")
    print(f"trainings delayed by reports {delayed:.1f} s; final reports stage {final_stage:.1f} s")
    print(f"added by the reports {added:.1f} s = {100 * added / (wall - added):.1f} % of the rest")


if __name__ == "__main__":
    main()

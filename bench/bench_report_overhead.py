"""Wall time the held-out report jobs added to a finished run, from what its database recorded.

Report jobs (ALGORITHM.md section 7.1) run on the workers a stage's jobs leave free and may run
on into the next stage. What they cost the run's wall time is:

- the wait of the stage's jobs for a worker a report still held: the jobs a stage submits
  together (an iteration's candidates; each round of a sequential selection, whose jobs are
  created together once the round before is settled) wait from their creation to the start of
  the last of them, beyond what the same wait is when nothing holds a worker (one submission's
  latency: the median over those batches of the wait of their first job). A batch of more jobs
  than `--workers` waits for its own jobs too: those are left out, and counted;
- the final held-out reports stage: from the end of the run's last job that is not a report
  (its last selection round, or its last candidate under the fixed rule) to the run's end.

The rest of the report work overlapped the stages' own jobs. Also printed: the workers' time
spent in report jobs. The estimate leaves out what a report's wait costs beyond the batch's own
start (a batch's jobs of unequal length); a run of the same config with no reports
(`--set report_episodes=0 --set final_report_episodes=1`: reports never decide, so it makes the
same decisions) measures the whole difference, docs/BENCHMARKS.md compares the two.

    python bench/bench_report_overhead.py --db minsub.db --run 1 [--workers 2]
"""

from __future__ import annotations

import argparse
import statistics
from collections.abc import Sequence
from datetime import datetime, timedelta

from sqlalchemy import func, select

from db.engine import make_readonly_engine
from db.models import Job, Run
from db.states import HELD_OUT_KINDS, JobKind

BATCH_GAP = timedelta(seconds=0.2)
"""Jobs of one kind and iteration created closer together than this were submitted together."""


def batches(
    rows: Sequence[tuple[JobKind, int, datetime, datetime]],
) -> list[list[tuple[datetime, datetime]]]:
    """(created, started) of the stage's jobs, by batch: same kind and iteration, created within
    `BATCH_GAP` of the one before."""
    out: list[list[tuple[datetime, datetime]]] = []
    last: tuple[JobKind, int, datetime] | None = None
    for kind, iteration, created, started in sorted(rows, key=lambda r: r[2]):
        if last is None or (kind, iteration) != last[:2] or created - last[2] > BATCH_GAP:
            out.append([])
        out[-1].append((created, started))
        last = (kind, iteration, created)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--db", default="minsub.db")
    parser.add_argument("--run", type=int, default=1)
    parser.add_argument("--workers", type=int, default=2, help="the run's workers")
    args = parser.parse_args()
    with make_readonly_engine(args.db).connect() as conn:
        created, finished = conn.execute(
            select(Run.created_at, Run.updated_at).where(Run.id == args.run)
        ).one()
        stage_jobs = conn.execute(
            select(Job.kind, Job.iteration, Job.created_at, Job.started_at).where(
                Job.run_id == args.run,
                Job.kind.not_in(HELD_OUT_KINDS),
                Job.kind != JobKind.POOL,  # R's reports are scheduled when the pool is done
                Job.reused_job_id.is_(None),
                Job.started_at.is_not(None),
            )
        ).all()
        last_stage_end = conn.scalar(
            select(func.max(Job.finished_at)).where(
                Job.run_id == args.run, Job.kind.not_in(HELD_OUT_KINDS)
            )
        )
        report_seconds = conn.scalar(
            select(func.sum(Job.eval_seconds)).where(
                Job.run_id == args.run, Job.kind.in_(HELD_OUT_KINDS)
            )
        )
    found = batches(stage_jobs)
    counted = [b for b in found if len(b) <= args.workers]
    waits = [(max(s for _, s in b) - b[0][0]).total_seconds() for b in counted]
    latency = statistics.median((min(s for _, s in b) - b[0][0]).total_seconds() for b in counted)
    delayed = sum(max(0.0, w - latency) for w in waits)
    wall = (finished - created).total_seconds()
    final_stage = (finished - last_stage_end).total_seconds() if last_stage_end else 0.0
    added = delayed + final_stage
    print(
        f"{len(found)} batches of stage jobs, {len(found) - len(counted)} left out (more jobs "
        f"than {args.workers} workers); one submission's latency {latency * 1e3:.0f} ms"
    )
    print(f"run wall time {wall:.1f} s; workers' time in report jobs {report_seconds or 0:.1f} s")
    print(f"stage jobs delayed by reports {delayed:.1f} s; final reports stage {final_stage:.1f} s")
    print(f"added by the reports {added:.1f} s = {100 * added / (wall - added):.1f} % of the rest")


if __name__ == "__main__":
    main()

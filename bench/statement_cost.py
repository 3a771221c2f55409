"""What a statement costs to build against what it costs to run: the reuse lookup of a batch
of 10 training keys (`db.lifecycle.reusable_jobs`) in its own transaction, with the statement
built at each call, built once (as the module now has it), and as raw SQL on the driver, each
500 times, thread CPU (docs/DESIGN-NOTES.md, "Hot statements are built once").

    python bench/statement_cost.py
"""

from __future__ import annotations

import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from bench_scale import synthetic_config
from sqlalchemy import func, select

from db import lifecycle
from db.engine import session_scope
from db.models import Job, Model
from db.open import open_writable
from db.states import JobState
from orchestrator.coordinator import create_run

KEYS = [f"k{i}" for i in range(10)]


def main() -> None:
    folder = Path(tempfile.mkdtemp(prefix="statement-cost-"))
    engine = open_writable(f"sqlite:///{folder}/minsub.db")
    create_run(engine, synthetic_config(candidates=8, task_seconds=1, iterations=1),
               storage_root=folder)  # fmt: skip

    def built_each_call() -> None:
        query = (
            select(Job.training_key, func.min(Job.id))
            .join(Model, Job.model_id == Model.id)
            .where(Job.training_key.in_(KEYS), Job.state == JobState.DONE)
            .group_by(Job.training_key)
        )
        with session_scope(engine) as session:
            dict(session.execute(query).all())

    def built_once() -> None:
        with session_scope(engine) as session:
            lifecycle.reusable_jobs(session, KEYS)

    def raw_sql() -> None:
        marks = ",".join("?" * len(KEYS))
        sql = (
            "SELECT training_key, min(jobs.id) FROM jobs JOIN models ON jobs.model_id = "
            f"models.id WHERE training_key IN ({marks}) AND state = 'done' GROUP BY training_key"
        )
        with session_scope(engine) as session:
            session.connection().connection.driver_connection.execute(sql, KEYS).fetchall()

    def empty() -> None:
        with session_scope(engine):
            pass

    variants: list[tuple[str, Callable[[], None]]] = [
        ("empty transaction", empty),
        ("built at each call", built_each_call),
        ("built once", built_once),
        ("raw SQL", raw_sql),
    ]
    for _ in range(2):  # twice, to see the drift
        for name, variant in variants:
            times = []
            for _ in range(500):
                began = time.thread_time()
                variant()
                times.append(time.thread_time() - began)
            print(f"{name:20s} {statistics.mean(times) * 1000:.3f} ms a call")


if __name__ == "__main__":
    main()

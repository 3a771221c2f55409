"""The coordinator's memory with a large stored pool: its cold read and update, in a fresh process.

Fills a SQLite database with `--models` x `--episodes` selection episodes (1,000 x 1,000 =
1,000,000 by default, synthetic costs) stored as a finished job's are (`bench_update.build`:
`jobs.episode_rows`, `repository.add_episodes`), then, in a new Python process, does what a
resumed coordinator does: builds the `Coordinator` and applies iteration 0's update over the
whole pool as trajectory demonstrations (reading every episode, the MinSub update, writing the
iteration and its support vectors). Reports that process's peak resident memory
(`resource.getrusage(RUSAGE_SELF).ru_maxrss`) after its imports and after the update.

    python bench/bench_memory.py [--models 1000] [--episodes 1000] [--db PATH]

`--db` keeps the database (built only when the file does not exist) for another measurement:
the update is measured on a copy of it, since it commits.
"""

from __future__ import annotations

import argparse
import json
import resource
import sqlite3
import subprocess
import sys
import tempfile
import time
from contextlib import closing
from pathlib import Path

import numpy as np
from sqlalchemy import text

RUN_ID = 1
"""the run `build` creates in a new database"""


def peak_rss_mb() -> float:
    """This process's peak resident memory so far, MB (Linux reports kB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def measure(url: str) -> None:
    """In the fresh process: one cold update; prints its figures as JSON."""
    from bench_update import timed_update  # the coordinator, the ORM, numpy, torch

    imported = peak_rss_mb()
    with tempfile.TemporaryDirectory() as storage:
        wall, cpu = timed_update(url, RUN_ID, Path(storage), warm=False)
    figures = {"rss_after_imports_mb": imported, "wall_s": wall, "cpu_s": cpu}
    print(json.dumps({**figures, "peak_rss_mb": peak_rss_mb()}))


def copy_database(source: Path, target: Path) -> None:
    """A consistent copy of a SQLite database, whatever its write-ahead log holds."""
    with closing(sqlite3.connect(source)) as reader, closing(sqlite3.connect(target)) as writer:
        reader.backup(writer)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", type=int, default=1000)
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--db", type=Path, help="database file to keep (default: a temporary one)")
    parser.add_argument("--measure", help=argparse.SUPPRESS)  # the fresh process: its url
    args = parser.parse_args()
    if args.measure:
        measure(args.measure)
        return
    with tempfile.TemporaryDirectory() as folder:
        work = Path(folder) / "bench.db"
        path = args.db or work
        if not path.exists():
            from bench_update import build

            start = time.perf_counter()
            rng = np.random.default_rng(0)
            build(f"sqlite:///{path.resolve()}", args.models, args.episodes, rng)
            size = path.stat().st_size / 1e6
            print(f"built in {time.perf_counter() - start:.0f} s: {size:.0f} MB")
        if path != work:
            copy_database(path, work)
        url = f"sqlite:///{work}"
        from db.engine import make_engine

        with make_engine(url).connect() as conn:
            episodes = conn.execute(text("SELECT count(*) FROM episodes")).scalar_one()
        child = subprocess.run(
            [sys.executable, __file__, "--measure", url], check=True, capture_output=True, text=True
        )
        figures = json.loads(child.stdout.strip().splitlines()[-1])
    print(f"{episodes:,} stored episodes ({args.models} models x {args.episodes}), cold update:")
    print(
        f"  peak RSS {figures['peak_rss_mb']:.0f} MB "
        f"({figures['rss_after_imports_mb']:.0f} MB after the imports)"
    )
    print(f"  update {figures['wall_s']:.2f} s wall, {figures['cpu_s']:.2f} s CPU")


if __name__ == "__main__":
    main()

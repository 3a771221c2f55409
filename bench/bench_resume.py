"""What a resume costs: the same run uninterrupted, and killed (SIGKILL, while a candidate is
training) then resumed, each in fresh processes with their own local Ray, in one script.

Reports the fixed cost of `resume` (process start, Ray start, reading the database, until the
first task is submitted again) and the total extra wall time of kill + resume over the
uninterrupted run (the fixed cost plus the trainings that were in flight and are run again).

    python bench/bench_resume.py [--preset smoke] [--set KEY=VALUE ...]
"""

from __future__ import annotations

import argparse
import os
import sqlite3
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path


def launch(args: list[str], folder: Path, env: dict[str, str] | None = None) -> tuple[float, int]:
    start = time.perf_counter()
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "cli",
            *args,
            "--db",
            str(folder / "minsub.db"),
            "--storage",
            str(folder / "runs"),
        ],
        capture_output=True,
        text=True,
        env=os.environ | (env or {}),
    )
    return time.perf_counter() - start, done.returncode


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="smoke")
    parser.add_argument("--set", action="append", default=[], dest="sets")
    args = parser.parse_args()
    config = ["--preset", args.preset, *(f"--set={s}" for s in args.sets)]
    with tempfile.TemporaryDirectory() as tmp:
        plain, killed = Path(tmp) / "plain", Path(tmp) / "killed"
        uninterrupted, code = launch(["launch", *config, "--workers", "2"], plain)
        assert code == 0
        before, code = launch(
            ["launch", *config, "--workers", "2"],
            killed,
            {"MINSUB_FAILPOINT": "candidate_job_stored:1"},
        )
        assert code == -9, code
        resume_started = datetime.now(UTC).replace(tzinfo=None)
        after, code = launch(["resume", "1", "--workers", "2"], killed)
        assert code == 0
        with sqlite3.connect(killed / "minsub.db") as conn:
            first = conn.execute(
                "SELECT min(started_at) FROM jobs WHERE started_at >= ?",
                (resume_started.isoformat(" "),),
            ).fetchone()[0]
            rerun = conn.execute("SELECT count(*) FROM jobs WHERE attempts > 1").fetchone()[0]
    fixed = (datetime.fromisoformat(first) - resume_started).total_seconds()
    print(f"preset {args.preset} {' '.join(args.sets)}")
    print(
        f"uninterrupted: {uninterrupted:.1f} s; killed after the first candidate was stored: "
        f"{before:.1f} s, then resume: {after:.1f} s"
    )
    print(f"resume, start to first task submitted: {fixed:.1f} s; jobs run twice: {rerun}")
    print(f"extra wall time of kill + resume: {before + after - uninterrupted:.1f} s")


if __name__ == "__main__":
    main()

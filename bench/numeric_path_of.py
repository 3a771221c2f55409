"""Which numeric code path trained a stored model: run its job again under each MKL setting.

A job is a pure function of its spec and the numeric path (`workers.numerics`), so running a
stored job again here, unpinned (``MINSUB_NUMERICS=native``) under each of MKL's code paths, and
comparing its episodes (env returns and lengths, on the job's own evaluation seeds) with the
stored ones names the path that made it, or none, when the stored model came from a path this
CPU cannot take. Episodes, not artifact hashes: a slim database (`db export`) keeps no artifacts,
and an artifact's hash covers its metadata, which names the pin since the pin exists. Each
setting is a fresh subprocess; `--parallel` of them run at once.

    python bench/numeric_path_of.py --db results/results.db --job 1
"""

from __future__ import annotations

import argparse
import json
import os
import sqlite3
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SETTINGS = ("unset", "AVX512_E1", "AVX512", "AVX2", "AVX", "SSE4_2", "COMPATIBLE")
"""MKL_CBWR values tried ("unset": MKL's own choice on this CPU; pinned: the project's pin)."""

CHILD = """
import json, sys
import workers
from workers.specs import JobSpec
from workers.training import run_job
result = run_job(JobSpec.from_json(json.loads(sys.stdin.read())))
print(json.dumps([[e.env_return, e.length] for e in result.episodes]))
"""


def episodes(spec: str, setting: str) -> list[list[float]]:
    env = {k: v for k, v in os.environ.items() if k != "MKL_CBWR"}
    if setting == "pinned":
        env.pop("MINSUB_NUMERICS", None)
    else:
        env["MINSUB_NUMERICS"] = "native"
        if setting != "unset":
            env["MKL_CBWR"] = setting
    done = subprocess.run(
        [sys.executable, "-c", CHILD],
        input=spec,
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    found: list[list[float]] = json.loads(done.stdout.strip().splitlines()[-1])
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--db", required=True, help="a SQLite database file")
    parser.add_argument("--job", type=int, required=True, help="a done training job's id")
    parser.add_argument("--settings", nargs="+", default=[*SETTINGS, "pinned"])
    parser.add_argument("--parallel", type=int, default=2)
    args = parser.parse_args()
    with sqlite3.connect(f"file:{args.db}?mode=ro", uri=True) as db:
        (spec,) = db.execute("SELECT spec FROM jobs WHERE id = ?", (args.job,)).fetchone()
        stored = [
            [ret, length]
            for ret, length in db.execute(
                "SELECT e.env_return, e.length FROM episodes e JOIN jobs j "
                "ON e.model_id = j.model_id AND e.purpose = 'selection' AND e.env_id = ? "
                "WHERE j.id = ? ORDER BY e.seed_index",
                (json.loads(spec)["env_id"], args.job),
            )
        ]
    print(f"job {args.job}, stored: returns {_returns(stored)}")
    with ThreadPoolExecutor(args.parallel) as pool:
        found = pool.map(lambda s: episodes(spec, s), args.settings)
        for setting, got in zip(args.settings, found, strict=True):
            mine = got[: len(stored)]  # the training env's episodes come first
            same = "the stored episodes" if mine == stored else "other episodes"
            print(f"MKL_CBWR {setting:<10} returns {_returns(mine)}: {same}")


def _returns(episodes: list[list[float]]) -> str:
    return ", ".join(f"{ret:.1f}" for ret, _ in episodes)


if __name__ == "__main__":
    main()

"""Which numeric code path trained a stored model: train its job again under each MKL setting.

A training is a pure function of its spec and the numeric path (`workers.numerics`), so training a
stored job's spec again here, unpinned (``MINSUB_NUMERICS=native``) under each of MKL's code
paths, and comparing the model's hash with the stored one names the path that made it (or none of
them, when the stored model came from a path this CPU cannot take). Each setting is a fresh
subprocess; `--parallel` of them run at once.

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
from workers.training import train
spec = JobSpec.from_json(json.loads(sys.stdin.read()))
print(train(spec.train).model_hash)
"""


def trained_hash(spec: str, setting: str) -> str:
    env = {k: v for k, v in os.environ.items() if k != "MKL_CBWR"}
    if setting == "pinned":
        env.pop("MINSUB_NUMERICS", None)
    else:
        env["MINSUB_NUMERICS"] = "native"
        if setting != "unset":
            env["MKL_CBWR"] = setting
    done = subprocess.run(
        [sys.executable, "-c", CHILD], input=spec, cwd=ROOT, env=env,
        capture_output=True, text=True, check=True,
    )
    return done.stdout.strip().splitlines()[-1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--db", required=True, help="a SQLite database file")
    parser.add_argument("--job", type=int, required=True, help="a done training job's id")
    parser.add_argument("--settings", nargs="+", default=[*SETTINGS, "pinned"])
    parser.add_argument("--parallel", type=int, default=2)
    args = parser.parse_args()
    with sqlite3.connect(f"file:{args.db}?mode=ro", uri=True) as db:
        spec, stored = db.execute(
            "SELECT j.spec, m.artifact_hash FROM jobs j JOIN models m ON m.id = j.model_id "
            "WHERE j.id = ?",
            (args.job,),
        ).fetchone()
    versions = json.loads(spec).get("versions")
    print(f"job {args.job}: stored model {stored[:12]} ({versions or 'versions in the run row'})")
    with ThreadPoolExecutor(args.parallel) as pool:
        hashes = pool.map(lambda s: trained_hash(spec, s), args.settings)
        for setting, digest in zip(args.settings, hashes, strict=True):
            same = "the stored model" if digest == stored else "another model"
            print(f"MKL_CBWR {setting:<10} {digest[:12]}  {same}")


if __name__ == "__main__":
    main()

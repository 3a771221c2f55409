"""Do two runs hold the same decisions? A check that a change leaves a preset's results bit for bit.

    minsub-orch launch --preset smoke --workers 2 --db A/minsub.db --storage A/runs  # code before
    minsub-orch launch --preset smoke --workers 2 --db B/minsub.db --storage B/runs  # code after
    python bench/same_decisions.py A/minsub.db B/minsub.db
    python bench/same_decisions.py A.db campaign.db --runs 1 36   # runs other than the first

Compares, between one run of each SQLite database (the first, unless `--runs` names them): the
run's models (origin, content hash, seed, timesteps, mean features and return, parent), every
column of every iteration, every episode of its models (purpose, env, seed, length, return,
outcome, costs), the pool events, and the run's scales, best model and result. Model ids differ
between two runs (they follow the order in which Ray returns the trainings), so every model is
named by its artifact hash; a model reused from an earlier run is the run's own row (its copy),
so another run's models and episodes are never compared.
Prints one line per part; exit status 0 when all are the same, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import sqlite3
import sys
from typing import Any

SKIPPED = {"id", "run_id", "created_at", "updated_at", "started_at", "finished_at", "heartbeat_at"}
"""Columns that differ between any two runs: ids and clocks."""


def decisions(path: str, run_id: int | None = None) -> dict[str, Any]:
    """What run `run_id` (default the first) of the database at `path` decided, with models
    named by hash."""
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    db.row_factory = sqlite3.Row
    if run_id is None:
        run_id = db.execute("SELECT min(id) FROM runs").fetchone()[0]
    name = {
        r["id"]: r["artifact_hash"]
        for r in db.execute("SELECT id, artifact_hash FROM models WHERE run_id = ?", (run_id,))
    }
    models = sorted(
        (
            r["origin"],
            r["artifact_hash"],
            r["seed"],
            r["timesteps"],
            r["features"],
            r["return_mean"],
            name.get(r["parent_id"]),
        )
        for r in db.execute("SELECT * FROM models WHERE run_id = ?", (run_id,))
    )
    iterations = [
        {
            k: name.get(v) if k.endswith("model_id") and v is not None else v
            for k, v in dict(r).items()
            if k not in SKIPPED
        }
        for r in db.execute('SELECT * FROM iterations WHERE run_id = ? ORDER BY "index"', (run_id,))
    ]
    episodes = sorted(
        (
            name[r["model_id"]],
            r["purpose"],
            r["env_id"],
            r["seed"],
            r["seed_index"],
            r["length"],
            repr(r["env_return"]),
            r["outcome"],
            r["costs"],
        )
        for r in db.execute(
            "SELECT e.* FROM episodes e JOIN models m ON m.id = e.model_id WHERE m.run_id = ?",
            (run_id,),
        )
    )
    events = sorted(
        (r["iteration"], name.get(r["model_id"]), r["event"], r["reason"])
        for r in db.execute("SELECT * FROM pool_events WHERE run_id = ?", (run_id,))
    )
    run = db.execute("SELECT * FROM runs WHERE id = ?", (run_id,)).fetchone()
    result = json.loads(run["result"]) if run["result"] else None
    if result is not None:
        result["model"] = name.get(result["model"])
    outcome = {
        "scales": run["scales"],
        "best_model": name.get(run["best_model_id"]),
        "result": result,
    }
    return {
        "models": models,
        "iterations": iterations,
        "episodes": episodes,
        "pool_events": events,
        "run": outcome,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before")
    parser.add_argument("after")
    parser.add_argument(
        "--runs", type=int, nargs=2, metavar=("BEFORE", "AFTER"), help="the run of each database"
    )
    args = parser.parse_args()
    runs = args.runs or (None, None)
    a, b = decisions(args.before, runs[0]), decisions(args.after, runs[1])
    same = True
    for part, value in a.items():
        equal = value == b[part]
        same &= equal
        print(f"{part:12s} {'same' if equal else 'DIFFERENT'} ({len(value)} entries)")
    print("result:", json.dumps(a["run"]["result"], default=str)[:300])
    sys.exit(0 if same else 1)


if __name__ == "__main__":
    main()

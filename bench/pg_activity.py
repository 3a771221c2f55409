"""Sample `pg_stat_activity` while a benchmark runs on a PostgreSQL server: where the
coordinator's connections spend their time (running a statement, idle in a transaction, idle,
waiting on a lock or for the client), for a timeline of a stall (docs/BENCHMARKS.md, "Scale").

    python bench/pg_activity.py --db postgresql://user@host:port/postgres --seconds 120 \
        --every 0.05 --out /tmp/activity.csv

Every `--every` seconds it reads the backends of client connections to databases named
`bench_scale_*` (the benchmark's) and writes one CSV row per backend: the sample's time, the
backend's pid, its state, its wait event, and the seconds since its transaction and its
statement began; at the end it prints, per state and wait event, the share of the samples.
"""

from __future__ import annotations

import argparse
import collections
import csv
import time
from pathlib import Path

import psycopg

QUERY = """
SELECT pid, state, coalesce(wait_event_type, ''), coalesce(wait_event, ''),
       extract(epoch FROM now() - xact_start), extract(epoch FROM now() - query_start),
       left(query, 60)
FROM pg_stat_activity
WHERE datname LIKE 'bench_scale_%' AND backend_type = 'client backend' AND pid <> pg_backend_pid()
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--db", required=True, help="the PostgreSQL server's URL")
    parser.add_argument("--seconds", type=float, default=120.0)
    parser.add_argument("--every", type=float, default=0.05)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    shares: collections.Counter[tuple[str, str]] = collections.Counter()
    with psycopg.connect(args.db, autocommit=True) as conn, args.out.open("w") as out:
        writer = csv.writer(out)
        writer.writerow(["t", "pid", "state", "wait_type", "wait", "xact_s", "query_s", "query"])
        end = time.monotonic() + args.seconds
        while time.monotonic() < end:
            now = time.time()
            for row in conn.execute(QUERY).fetchall():
                writer.writerow([f"{now:.3f}", *row])
                shares[(row[1] or "", f"{row[2]}:{row[3]}" if row[2] else "")] += 1
            time.sleep(args.every)
    total = sum(shares.values()) or 1
    for (state, wait), count in shares.most_common():
        print(f"{100 * count / total:5.1f} %  {state:<22} {wait}")


if __name__ == "__main__":
    main()

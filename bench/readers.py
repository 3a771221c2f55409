"""Readers of a database that a run is writing: processes that each run `minsub-orch status RUN
--json` and `minsub-orch sql QUERY` in turn, as fresh processes, until told to stop, and record
every invocation (tests/cli/test_readers.py, bench/bench_readers.py).

A reader is this file run as a script (`python bench/readers.py URL RUN QUERY STOP`): it imports
nothing of the project, so that it costs what the commands cost. It writes one JSON line per
invocation to its standard output and stops, between two commands, once the file STOP exists.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import dataclass
from itertools import cycle
from pathlib import Path
from types import TracebackType

LOCKED = "database is locked"
JOBS_QUERY = """SELECT kind, iteration, slot, state, attempts, host, node_id,
       round(CAST(train_seconds AS NUMERIC), 1) AS train_s,
       round(CAST(eval_seconds AS NUMERIC), 1) AS eval_s
FROM jobs
WHERE run_id = 1
ORDER BY iteration, slot"""
"""docs/SQL.md's "Where and how long each training ran" (of run 1), on the table that each
result writes (both backends)"""


@dataclass(frozen=True)
class Reading:
    """One invocation of a reading command by reader number `reader`."""

    reader: int
    command: str
    """`status` or `sql`"""
    started: float
    finished: float
    """epoch seconds"""
    returncode: int
    locked: bool
    """whether its output said "database is locked" (whatever its exit code)"""
    error: str
    """the end of its output when it failed, else empty"""

    @property
    def failed(self) -> bool:
        return self.returncode != 0 or self.locked


class Readers:
    """`count` reader processes on run `run_id` of the database at `url`, while the `with` lasts;
    their files are in `folder`."""

    def __init__(self, url: str, run_id: int, query: str, *, count: int, folder: Path) -> None:
        self.args = [url, str(run_id), query, str(folder / "stop")]
        self.count, self.folder = count, folder
        self._processes: list[subprocess.Popen[bytes]] = []

    def __enter__(self) -> Readers:
        self.folder.mkdir(parents=True, exist_ok=True)
        for n in range(self.count):
            with (self.folder / f"reader-{n}.jsonl").open("wb") as out:
                process = subprocess.Popen([sys.executable, __file__, *self.args], stdout=out)
            self._processes.append(process)
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        value: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        """Let each reader end the command it is running, or kill it when leaving on an error."""
        (self.folder / "stop").touch()
        for process in self._processes:
            if kind is not None:
                process.kill()
            process.wait(timeout=300)

    def readings(self) -> list[Reading]:
        """Every invocation finished so far (a line still being written is left for later)."""
        found = []
        for n in range(self.count):
            text = (self.folder / f"reader-{n}.jsonl").read_text()
            for line in text.splitlines(keepends=True):
                if line.endswith("\n"):
                    found.append(Reading(reader=n, **json.loads(line)))
        return found


def read(url: str, run_id: str, query: str, stop: Path) -> None:
    """One reader: the two commands in turn until `stop` exists, a JSON line per invocation."""
    commands = cycle([("status", ["status", run_id, "--json"]), ("sql", ["sql", query])])
    while not stop.exists():
        name, args = next(commands)
        started = time.time()
        done = subprocess.run(
            [sys.executable, "-m", "cli", *args, "--db", url], capture_output=True, text=True
        )
        output = done.stdout + done.stderr
        locked = LOCKED in output
        line = {
            "command": name,
            "started": started,
            "finished": time.time(),
            "returncode": done.returncode,
            "locked": locked,
            "error": output[-2000:] if done.returncode != 0 or locked else "",
        }
        print(json.dumps(line), flush=True)


if __name__ == "__main__":
    url, run_id, query, stop = sys.argv[1:]
    read(url, run_id, query, Path(stop))

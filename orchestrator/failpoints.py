"""Named fault points for the resume and fault tests: `MINSUB_FAILPOINT=name[:n[:KIND]]` acts
on the coordinator the n-th time (default 1st) it passes `failpoint(name)`. KIND is a signal to
itself: `KILL` (the default; a crash), `INT` (a Ctrl-C at an exact moment) or `STOP` (frozen
until a `SIGCONT`, so that a test can restart its database server meanwhile); or a failed
commit: `FULL` (disk full) or `LOCKED` (database locked past the busy timeout) make the next
commit of this process fail with the error the database driver raises for it; or a full disk
under the artifacts: `ENOSPC` makes the next model artifact this process writes fail as a write
to a full disk does (`disk_full`). Unset, a failpoint costs a dict lookup.
"""

from __future__ import annotations

import errno
import os
import signal
from collections import Counter
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from sqlalchemy import Connection

_hits: Counter[str] = Counter()
_SIGNALS = {"KILL": signal.SIGKILL, "INT": signal.SIGINT, "STOP": signal.SIGSTOP}
_COMMIT_ERRORS = {"FULL": "database or disk is full", "LOCKED": "database is locked"}
"""SQLite's messages (SQLITE_FULL, SQLITE_BUSY)"""
_armed: set[str] = set()
"""the write faults armed (`ENOSPC`), each for the next write that checks it"""


def failpoint(name: str) -> None:
    spec = os.environ.get("MINSUB_FAILPOINT")
    if not spec:
        return
    target, _, rest = spec.partition(":")
    if target != name:
        return
    count, _, kind = rest.partition(":")
    _hits[name] += 1
    if _hits[name] != int(count or 1):
        return
    if kind in _COMMIT_ERRORS:
        _fail_next_commit(_COMMIT_ERRORS[kind])
    elif kind == "ENOSPC":
        _armed.add(kind)
    else:
        os.kill(os.getpid(), _SIGNALS[kind or "KILL"])


def _fail_next_commit(message: str) -> None:
    """The next commit of any engine fails as the driver's would: raised once the transaction's
    statements have run, in place of the driver's commit, so that the transaction rolls back."""
    # Here: `orchestrator.artifacts` imports this module for `--help` and `config show` too.
    from sqlalchemy import Engine, event, exc

    def fail(conn: Connection) -> None:
        error = conn.dialect.loaded_dbapi.OperationalError(message)
        raise exc.OperationalError("COMMIT", None, error)

    event.listen(Engine, "commit", fail, once=True)


def disk_full() -> None:
    """Raise what a write to a full disk raises (no file name: a write, not an open), once an
    `ENOSPC` failpoint has armed it; then never again."""
    if "ENOSPC" in _armed:
        _armed.discard("ENOSPC")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

"""Named crash points for the resume tests: `MINSUB_FAILPOINT=name[:n]` SIGKILLs the coordinator
the n-th time (default 1st) it passes `failpoint(name)`. Unset, a failpoint costs a dict lookup.
"""

from __future__ import annotations

import os
import signal
from collections import Counter

_hits: Counter[str] = Counter()


def failpoint(name: str) -> None:
    spec = os.environ.get("MINSUB_FAILPOINT")
    if not spec:
        return
    target, _, count = spec.partition(":")
    if target != name:
        return
    _hits[name] += 1
    if _hits[name] == int(count or 1):
        os.kill(os.getpid(), signal.SIGKILL)

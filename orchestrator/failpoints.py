"""Named crash points for the resume tests: `MINSUB_FAILPOINT=name[:n[:INT]]` sends SIGKILL (or,
with `INT`, SIGINT: a Ctrl-C at an exact moment) to the coordinator the n-th time (default 1st)
it passes `failpoint(name)`. Unset, a failpoint costs a dict lookup.
"""

from __future__ import annotations

import os
import signal
from collections import Counter

_hits: Counter[str] = Counter()
_SIGNALS = {"KILL": signal.SIGKILL, "INT": signal.SIGINT}


def failpoint(name: str) -> None:
    spec = os.environ.get("MINSUB_FAILPOINT")
    if not spec:
        return
    target, _, rest = spec.partition(":")
    if target != name:
        return
    count, _, kind = rest.partition(":")
    _hits[name] += 1
    if _hits[name] == int(count or 1):
        os.kill(os.getpid(), _SIGNALS[kind or "KILL"])

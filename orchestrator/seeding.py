"""Seeds are data: every seed of a run is derived from the run seed and what it is for.

    candidate i of iteration t:  derive_seed(run_seed, "candidate", t, i)
    novice in pool slot p:       derive_seed(run_seed, "pool", p)
    final retraining learner i:  derive_seed(run_seed, "final", i)
    selection episode m:         derive_seed(run_seed, "eval", m)
    report episode m:            derive_seed(run_seed, "report", m)

The derivation (numpy's SeedSequence over the run seed and the path, strings hashed with CRC-32)
is stable across processes, machines and Python versions, so a resumed or re-run job gets the
same seed, and candidates of one iteration all face the same evaluation terrain.
"""

from __future__ import annotations

import zlib
from functools import cache

import numpy as np


def derive_seed(run_seed: int, *path: int | str) -> int:
    """A seed in [0, 2**31) for `path` under `run_seed`."""
    words = [run_seed] + [zlib.crc32(p.encode()) if isinstance(p, str) else p for p in path]
    if any(w < 0 for w in words):
        raise ValueError(f"seed path must be non-negative, got {(run_seed, *path)}")
    state = np.random.SeedSequence(words).generate_state(1, dtype=np.uint32)
    return int(state[0] >> 1)


@cache
def eval_seeds(run_seed: int, episodes: int) -> tuple[int, ...]:
    """The M common selection seeds of a run (ALGORITHM.md section 2); derived once per
    process (every job of a stage names them)."""
    return tuple(derive_seed(run_seed, "eval", m) for m in range(episodes))


@cache
def report_seeds(run_seed: int, episodes: int) -> tuple[int, ...]:
    """The held-out report seeds of a run (ALGORITHM.md section 7.1); the config refuses a run
    whose report seeds meet its selection seeds."""
    return tuple(derive_seed(run_seed, "report", m) for m in range(episodes))

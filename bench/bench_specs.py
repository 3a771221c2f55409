"""The coordinator's CPU per job spent on job specs: building and checking a `TrainSpec`, reading
a stored `JobSpec` back (`JobSpec.from_json`, once per job and stage), and rebuilding one with
`dataclasses.replace` (what a submission did for every training until it only did so for an
attempt with checkpoints or TensorBoard folders). A quick-preset candidate of BipedalWalker-v3
with 40 selection seeds and an extra env. Thread CPU time, medians of 5 x 2,000 calls.

    python bench/bench_specs.py
    PYTHONPATH=/path/to/an/older/tree python bench/bench_specs.py   # the same on older code
"""

from __future__ import annotations

import dataclasses
import statistics
import time
from collections.abc import Callable

from workers.specs import JobSpec, TrainSpec

CALLS = 2_000
REPEATS = 5


def train_spec() -> TrainSpec:
    weights = {"progress": 1.0, "torque": 0.5, "fall": 2.0}
    return TrainSpec("BipedalWalker-v3", weights, 7, 204_800, hyperparams={"n_steps": 1024})


def per_call_ms(work: Callable[[], object]) -> float:
    """Median over repeats of the thread CPU time per call of `work`, in ms."""
    times = []
    for _ in range(REPEATS):
        start = time.thread_time()
        for _ in range(CALLS):
            work()
        times.append((time.thread_time() - start) / CALLS * 1e3)
    return statistics.median(times)


def main() -> None:
    stored = JobSpec(train_spec(), tuple(range(10, 50)), ("BipedalWalkerHardcore-v3",)).to_json()
    spec = JobSpec.from_json(stored)
    assert spec.train is not None

    def rebuilt() -> JobSpec:
        assert spec.train is not None
        train = dataclasses.replace(spec.train, checkpoint_dir=None, tensorboard_dir=None)
        return dataclasses.replace(spec, train=train)

    for name, work in (
        ("TrainSpec built and checked", train_spec),
        ("JobSpec.from_json (a stored spec read back)", lambda: JobSpec.from_json(stored)),
        ("a spec rebuilt for a submission (two replace calls)", rebuilt),
    ):
        print(f"{name:<52} {per_call_ms(work):.4f} ms")


if __name__ == "__main__":
    main()

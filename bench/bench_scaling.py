"""Speedup of 2 workers over 1 on the same iteration: S = 2 candidate trainings of one iteration
(same specs, same seeds) dispatched through `RayDispatcher` with `workers=1`, then `workers=2`,
on one local Ray with 2 CPUs, in one run and interleaved.

    python bench/bench_scaling.py [--env BipedalWalker-v3] [--timesteps 32768] [--repeats 2]
"""

from __future__ import annotations

import argparse
import statistics
import time

from orchestrator.dispatcher import RayDispatcher
from orchestrator.seeding import derive_seed, eval_seeds
from workers.training import JobSpec, TrainSpec


def iteration_specs(env_id: str, timesteps: int) -> list[JobSpec]:
    return [
        JobSpec(
            train=TrainSpec(
                env_id=env_id,
                weights={},
                seed=derive_seed(0, "candidate", 0, i),
                timesteps=timesteps,
            ),
            eval_seeds=eval_seeds(0, 5),
        )
        for i in range(2)
    ]


def run_iteration(
    dispatcher: RayDispatcher, workers: int, specs: list[JobSpec]
) -> tuple[float, float]:
    """Wall time of the iteration and the sum of its tasks' in-worker times."""
    dispatcher.workers = workers
    queue = list(enumerate(specs))
    busy = 0.0
    start = time.perf_counter()
    while queue or dispatcher.in_flight:
        while queue and dispatcher.in_flight < workers:
            key, spec = queue.pop(0)
            dispatcher.submit(key, spec, None)
        for outcome in dispatcher.wait(0.2):
            assert outcome.result is not None, outcome.traceback
            busy += outcome.result.train_seconds + outcome.result.eval_seconds
    return time.perf_counter() - start, busy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="BipedalWalker-v3")
    parser.add_argument("--timesteps", type=int, default=32_768)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    dispatcher = RayDispatcher(workers=2)
    specs = iteration_specs(args.env, args.timesteps)
    run_iteration(dispatcher, 2, iteration_specs(args.env, 2048))  # warm the worker processes
    walls: dict[int, list[float]] = {1: [], 2: []}
    print(f"{args.env}, S = 2 candidates x {args.timesteps} timesteps, 2 CPUs")
    print("| repeat | workers | wall s | sum of task s |")
    print("|--:|--:|--:|--:|")
    for repeat in range(args.repeats):
        for workers in (1, 2) if repeat % 2 == 0 else (2, 1):
            wall, busy = run_iteration(dispatcher, workers, specs)
            walls[workers].append(wall)
            print(f"| {repeat} | {workers} | {wall:.1f} | {busy:.1f} |")
    one, two = statistics.median(walls[1]), statistics.median(walls[2])
    print(f"\nmedian wall: 1 worker {one:.1f} s, 2 workers {two:.1f} s; speedup {one / two:.2f}x")


if __name__ == "__main__":
    main()

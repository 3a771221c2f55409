"""Where an evaluation step's time goes beyond the raw env's step: the pieces `bench_eval.py`
does not time apart (docs/BENCHMARKS.md, "The preset as it is, the sequential evaluator against
groups of five"). On a model (`--db/--run`: the run's result; or `--model`), 20 seeds of
BipedalWalker-v3 unless told otherwise, this thread's CPU time:

- ``--floor N``: N rounds, in a rotating order, of the raw env (``gymnasium.make``, made, reset
  and stepped through the recorded actions), the side-by-side loop at its floor (groups of
  ``GROUP_EPISODES``, the batched policy and the envs' steps and nothing else) on
  ``gymnasium.make`` envs and on the bare env in a ``TimeLimit``, ``evaluate``, and ``evaluate``
  with the garbage collector off; each one's ratio to its round's raw env (median, quartiles);
- ``--profile``: cProfile of one ``evaluate``, the functions of most own time;
- ``--per-episode``: the median of 200 makes (with and without gymnasium's env checker), of
  make, reset, first step and close, and of a reset alone;
- ``--gc N``: after training a PPO model for 4,096 steps in this process (a worker's heap), the
  collections per ``evaluate`` by generation and their time (``gc.callbacks``), and N pairs of
  ``evaluate`` with the collector on and off (the order alternating): the median ratio.

    python bench/bench_eval_parts.py --db minsub.db --run 1 --floor 10 --profile \
        --per-episode --gc 8
"""

from __future__ import annotations

import argparse
import cProfile
import gc
import pstats
import statistics
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from bench_eval import FIRST_SEED, raw_env_seconds, record_actions, result_model_path, timed

import workers  # noqa: F401  (the numeric pin, before torch loads)
from workers.batched import BatchedPolicy
from workers.envs import horizon, make
from workers.model_bytes import LoadedModel, load_model
from workers.training import GROUP_EPISODES, episode_groups, evaluate, single_thread


@contextmanager
def collector_off() -> Iterator[None]:
    gc.disable()
    try:
        yield
    finally:
        gc.enable()


def floor_loop(
    policy: BatchedPolicy, factory: Callable[[], gym.Env[Any, Any]], seeds: Sequence[int]
) -> float:
    """CPU seconds of the side-by-side loop with only the policy calls and the steps."""
    t = time.thread_time()
    for group in episode_groups(seeds):
        envs = [factory() for _ in group]
        obs = [env.reset(seed=seed)[0] for env, seed in zip(envs, group, strict=True)]
        live = list(range(len(group)))
        while live:
            actions = policy(np.stack([obs[i] for i in live]))
            still = []
            for i, action in zip(live, actions, strict=True):
                obs[i], _, terminated, truncated, _ = envs[i].step(action)
                if not (terminated or truncated):
                    still.append(i)
            live = still
        for env in envs:
            env.close()
    return time.thread_time() - t


def bench_floor(loaded: LoadedModel, env_id: str, seeds: list[int], rounds: int) -> None:
    actions = record_actions(loaded, env_id, seeds)
    steps = sum(len(a) for a in actions)
    policy = BatchedPolicy(loaded)
    limit = horizon(env_id)

    def bare() -> gym.Env[Any, Any]:
        return gym.wrappers.TimeLimit(gym.make(env_id).unwrapped, limit)

    def evaluate_gc_off() -> float:
        with collector_off():
            return timed(lambda: evaluate(policy, env_id, seeds))[0]

    variants: list[tuple[str, Callable[[], float]]] = [
        ("raw env", lambda: raw_env_seconds(env_id, seeds, actions)),
        ("floor, gymnasium.make", lambda: floor_loop(policy, lambda: gym.make(env_id), seeds)),
        ("floor, bare env", lambda: floor_loop(policy, bare, seeds)),
        ("evaluate", lambda: timed(lambda: evaluate(policy, env_id, seeds))[0]),
        ("evaluate, collector off", evaluate_gc_off),
    ]
    samples: dict[str, list[float]] = {name: [] for name, _ in variants}
    for r in range(rounds):
        for name, run in variants[r % len(variants) :] + variants[: r % len(variants)]:
            samples[name].append(run())
    raws = samples["raw env"]
    print(f"\n{env_id}: {len(seeds)} episodes, {steps} steps, {rounds} rounds")
    for name, seconds in samples.items():
        ratios = [t / base for t, base in zip(seconds, raws, strict=True)]
        q1, median, q3 = statistics.quantiles(ratios, n=4) if rounds > 1 else ratios * 3
        per = statistics.median(seconds) / steps * 1e3
        print(
            f"  {name:<24} {per:.4f} ms/step, to its round's raw env {median:.3f} "
            f"[{q1:.3f}, {q3:.3f}]"
        )


def bench_profile(policy: BatchedPolicy, env_id: str, seeds: list[int]) -> None:
    evaluate(policy, env_id, seeds)  # warm
    profile = cProfile.Profile()
    profile.enable()
    evaluate(policy, env_id, seeds)
    profile.disable()
    pstats.Stats(profile).sort_stats("tottime").print_stats(25)


def bench_per_episode(env_id: str) -> None:
    zero = np.zeros(make(env_id).action_space.shape or (), np.float32)

    def median_ms(run: Callable[[int], object], n: int = 200) -> float:
        spent = []
        for i in range(n):
            t = time.perf_counter()
            run(i)
            spent.append(time.perf_counter() - t)
        return statistics.median(spent) * 1e3

    def whole(checker: bool) -> Callable[[int], None]:
        def run(seed: int) -> None:
            env = make(env_id, disable_env_checker=not checker)
            env.reset(seed=seed)
            env.step(zero)
            env.close()

        return run

    kept = make(env_id)
    print(f"\n{env_id}, medians of 200:")
    print(f"  make and close              {median_ms(lambda i: make(env_id).close()):.3f} ms")
    print(
        f"  the same, checker off       "
        f"{median_ms(lambda i: make(env_id, disable_env_checker=True).close()):.3f} ms"
    )
    print(f"  make, reset, step, close    {median_ms(whole(True)):.3f} ms")
    print(f"  the same, checker off       {median_ms(whole(False)):.3f} ms")
    print(f"  reset alone                 {median_ms(lambda i: kept.reset(seed=i)):.3f} ms")


def bench_gc(loaded: LoadedModel, env_id: str, seeds: list[int], pairs: int) -> None:
    from stable_baselines3 import PPO

    PPO("MlpPolicy", make(env_id), n_steps=2048, seed=0).learn(4096)
    print(f"\ngarbage collector: {len(gc.get_objects())} tracked objects after a PPO training")
    count = {g: 0 for g in range(3)}
    spent = {g: 0.0 for g in range(3)}
    began = [0.0]

    def watch(phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            began[0] = time.perf_counter()
        else:
            count[info["generation"]] += 1
            spent[info["generation"]] += time.perf_counter() - began[0]

    on: list[float] = []
    off: list[float] = []
    for n in range(pairs):
        for collector in (True, False) if n % 2 == 0 else (False, True):
            run = partial(evaluate, BatchedPolicy(loaded), env_id, seeds)
            if collector:
                gc.callbacks.append(watch)
                on.append(timed(run)[0])
                gc.callbacks.remove(watch)
            else:
                with collector_off():
                    off.append(timed(run)[0])
    for g in range(3):
        print(
            f"  generation {g}: {count[g] / pairs:.3f} collections and "
            f"{spent[g] / pairs * 1e3:.1f} ms an evaluation"
        )
    ratios = [a / b for a, b in zip(on, off, strict=True)]
    print(
        f"  an evaluation {statistics.median(on):.3f} s; on / off, median of {pairs} pairs: "
        f"{statistics.median(ratios):.3f}"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--db", type=Path)
    parser.add_argument("--run", type=int, default=1)
    parser.add_argument("--model", type=Path, help="a model artifact (instead of --db/--run)")
    parser.add_argument("--env-id", default="BipedalWalker-v3")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--floor", type=int, help="rounds (see the docstring)")
    parser.add_argument("--profile", action="store_true")
    parser.add_argument("--per-episode", action="store_true")
    parser.add_argument("--gc", type=int, help="pairs (see the docstring)")
    args = parser.parse_args()
    path = args.model or (result_model_path(args.db, args.run) if args.db else None)
    if path is None:
        parser.error("give --model or --db")
    loaded = load_model(path.read_bytes())
    seeds = list(range(FIRST_SEED, FIRST_SEED + args.episodes))
    print(f"model {path.name}, groups of {GROUP_EPISODES}", flush=True)
    with single_thread():
        if args.floor:
            bench_floor(loaded, args.env_id, seeds, args.floor)
        if args.profile:
            bench_profile(BatchedPolicy(loaded), args.env_id, seeds)
        if args.per_episode:
            bench_per_episode(args.env_id)
        if args.gc:  # last: it trains in this process, which changes its heap
            bench_gc(loaded, args.env_id, seeds, args.gc)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Overhead of the reward-components wrapper on BipedalWalker's step time.

Three variants of the same env, stepped with the same seeded random actions:

- ``raw``: ``gymnasium.make(env_id)`` (gymnasium's own wrappers: checker, order, time limit);
- ``components``: ``workers.envs.make(env_id)`` (adds :class:`BipedalComponents`);
- ``weighted``: ``WeightedReward(workers.envs.make(env_id), {"torque": 0.5})`` on top.

Each repeat runs a block of steps of every variant, in a rotating order (interleaved, so that
drift in the machine's speed hits all variants alike), all from the same seed with the same
actions, so that the three follow the same trajectory. Only ``env.step`` is timed (the resets are
timed and subtracted), by default in this thread's CPU time (``time.thread_time``: other processes
on the machine do not count; ``--clock wall`` for ``time.perf_counter``). Printed: the median over
repeats of the mean step time per block and its ratio to ``raw``, the minimum, and the median of
the per-repeat ratios (each variant against the ``raw`` block run next to it).

A paired cross-check (wall clock): ``BipedalComponents`` over a thin timer wrapper, timing both the
whole step and the inner env's step in the same call; their difference is the wrapper's own cost
(slightly overestimated: it includes one extra wrapper call). On a loaded machine the wall-clock
inner step is inflated by the other processes, so its percentage understates; the absolute cost
against the CPU-time raw step is the figure to read.

Run: ``python bench/bench_envs.py [--env-id BipedalWalker-v3] [--repeats 61] [--steps 500]``.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from workers.envs import BipedalComponents, WeightedReward, make

Factory = Callable[[], gym.Env[Any, Any]]


def variants(env_id: str) -> dict[str, Factory]:
    return {
        "raw": lambda: gym.make(env_id),
        "components": lambda: make(env_id),
        "weighted": lambda: WeightedReward(make(env_id), {"torque": 0.5}),
    }


class _InnerTimer(gym.Wrapper[Any, Any, Any, Any]):
    """Accumulates the time spent in the wrapped env's ``step``."""

    def __init__(self, env: gym.Env[Any, Any]) -> None:
        super().__init__(env)
        self.elapsed = 0.0

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        t0 = time.perf_counter()
        out = self.env.step(action)
        self.elapsed += time.perf_counter() - t0
        return out


def time_block(
    env: gym.Env[Any, Any],
    actions: np.ndarray,
    seed: int,
    clock: Callable[[], float] = time.thread_time,
) -> float:
    """Mean seconds per ``env.step`` over ``actions``; the resets are timed and subtracted."""
    env.reset(seed=seed)
    in_resets = 0.0
    start = clock()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            r0 = clock()
            env.reset()
            in_resets += clock() - r0
    return (clock() - start - in_resets) / len(actions)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env-id", default="BipedalWalker-v3")
    parser.add_argument("--repeats", type=int, default=61)
    parser.add_argument("--steps", type=int, default=500, help="steps per block")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--clock", choices=["cpu", "wall"], default="cpu")
    args = parser.parse_args(argv)
    clock = time.thread_time if args.clock == "cpu" else time.perf_counter

    factories = variants(args.env_id)
    envs = {name: factory() for name, factory in factories.items()}
    rng = np.random.default_rng(args.seed)
    names = list(envs)
    times: dict[str, list[float]] = {name: [] for name in names}
    for name in names:  # warm-up
        time_block(envs[name], rng.uniform(-1, 1, (200, 4)).astype(np.float32), args.seed, clock)
    for rep in range(args.repeats):
        actions = rng.uniform(-1.0, 1.0, size=(args.steps, 4)).astype(np.float32)
        order = names[rep % len(names) :] + names[: rep % len(names)]
        for name in order:
            times[name].append(time_block(envs[name], actions, args.seed + rep, clock))

    inner = _InnerTimer(gym.make(args.env_id))
    paired = BipedalComponents(inner)
    overheads: list[float] = []
    own_ratios: list[float] = []
    for rep in range(args.repeats):
        actions = rng.uniform(-1.0, 1.0, size=(args.steps, 4)).astype(np.float32)
        inner.elapsed = 0.0
        total = time_block(paired, actions, args.seed + rep, time.perf_counter)
        inner_step = inner.elapsed / len(actions)
        overheads.append(total - inner_step)
        own_ratios.append((total - inner_step) / inner_step)

    raw = statistics.median(times["raw"])
    print(
        f"env {args.env_id}, {args.repeats} repeats x {args.steps} steps, interleaved, "
        f"{args.clock} clock"
    )
    print(f"python {platform.python_version()}, gymnasium {gym.__version__}, {platform.machine()}")
    raw_min = min(times["raw"])
    print(
        f"{'variant':<12}{'median us/step':>16}{'ratio':>8}{'overhead us':>13}"
        f"{'min us/step':>13}{'min ratio':>11}{'median per-repeat ratio':>25}"
    )
    for name in names:
        med, low = statistics.median(times[name]), min(times[name])
        per_rep = statistics.median(t / r for t, r in zip(times[name], times["raw"], strict=True))
        print(
            f"{name:<12}{med * 1e6:>16.2f}{med / raw:>8.4f}{(med - raw) * 1e6:>13.2f}"
            f"{low * 1e6:>13.2f}{low / raw_min:>11.4f}{per_rep:>25.4f}"
        )
    own = statistics.median(overheads)
    print(
        f"paired: BipedalComponents' own cost {own * 1e6:.2f} us/step (wall clock) = "
        f"{own / raw:.2%} of the raw median step above, "
        f"{statistics.median(own_ratios):.2%} of the inner step timed in the same calls"
    )


if __name__ == "__main__":
    main()

"""Overhead of the reward-components wrapper on BipedalWalker's step time.

Three variants of the same env, stepped with the same seeded random actions:

- ``raw``: ``gymnasium.make(env_id)`` (gymnasium's own wrappers: checker, order, time limit);
- ``components``: ``workers.envs.make(env_id)`` (adds :class:`BipedalComponents`);
- ``weighted``: ``WeightedReward(workers.envs.make(env_id), {"torque": 0.5})`` on top.

Each repeat runs a block of steps of every variant, in a rotating order (interleaved, so that
drift in the machine's speed hits all variants alike); only ``env.step`` is timed (resets are not).
The figure is the median over repeats of the mean step time per block, and the ratio to ``raw``
(the minimum over repeats is printed beside it).

A paired cross-check, less sensitive to a loaded machine: ``BipedalComponents`` over a thin timer
wrapper, timing both the whole step and the inner env's step in the same call; their difference is
the wrapper's own cost (slightly overestimated: it includes one extra wrapper call).

Run: ``python bench/bench_envs.py [--env-id BipedalWalker-v3] [--repeats 21] [--steps 2000]``.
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


def time_block(env: gym.Env[Any, Any], actions: np.ndarray, seed: int) -> float:
    """Mean seconds per ``env.step`` over ``actions`` (resets excluded)."""
    env.reset(seed=seed)
    clock = time.perf_counter
    total = 0.0
    for action in actions:
        t0 = clock()
        _, _, terminated, truncated, _ = env.step(action)
        total += clock() - t0
        if terminated or truncated:
            env.reset()
    return total / len(actions)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env-id", default="BipedalWalker-v3")
    parser.add_argument("--repeats", type=int, default=21)
    parser.add_argument("--steps", type=int, default=2000, help="steps per block")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    factories = variants(args.env_id)
    envs = {name: factory() for name, factory in factories.items()}
    rng = np.random.default_rng(args.seed)
    names = list(envs)
    times: dict[str, list[float]] = {name: [] for name in names}
    for name in names:  # warm-up
        time_block(envs[name], rng.uniform(-1, 1, (200, 4)).astype(np.float32), args.seed)
    for rep in range(args.repeats):
        actions = rng.uniform(-1.0, 1.0, size=(args.steps, 4)).astype(np.float32)
        order = names[rep % len(names) :] + names[: rep % len(names)]
        for name in order:
            times[name].append(time_block(envs[name], actions, args.seed + rep))

    inner = _InnerTimer(gym.make(args.env_id))
    paired = BipedalComponents(inner)
    overheads: list[float] = []
    for rep in range(args.repeats):
        actions = rng.uniform(-1.0, 1.0, size=(args.steps, 4)).astype(np.float32)
        inner.elapsed = 0.0
        total = time_block(paired, actions, args.seed + rep)
        overheads.append(total - inner.elapsed / len(actions))

    raw = statistics.median(times["raw"])
    print(f"env {args.env_id}, {args.repeats} repeats x {args.steps} steps, interleaved")
    print(f"python {platform.python_version()}, gymnasium {gym.__version__}, {platform.machine()}")
    raw_min = min(times["raw"])
    print(
        f"{'variant':<12}{'median us/step':>16}{'ratio to raw':>14}{'overhead us':>13}"
        f"{'min us/step':>13}{'min ratio':>11}"
    )
    for name in names:
        med, low = statistics.median(times[name]), min(times[name])
        print(
            f"{name:<12}{med * 1e6:>16.2f}{med / raw:>14.4f}{(med - raw) * 1e6:>13.2f}"
            f"{low * 1e6:>13.2f}{low / raw_min:>11.4f}"
        )
    own = statistics.median(overheads)
    print(
        f"paired: BipedalComponents' own cost {own * 1e6:.2f} us/step "
        f"= {own / raw:.2%} of the raw step"
    )


if __name__ == "__main__":
    main()

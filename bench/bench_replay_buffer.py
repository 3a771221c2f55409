"""What a warm-started TD3 child gains from its parent's replay buffer, against the fresh buffer
that the project gives it (docs/DESIGN-NOTES.md, "Warm start of an off-policy learner").

A proxy, not BipedalWalker itself: Pendulum-v1, whose rl-baselines3-zoo TD3 entry has
BipedalWalker-v3's settings (gamma 0.98, buffer 200,000, learning_starts 10,000, normal action
noise 0.1, train_freq 1, gradient_steps 1, learning rate 1e-3, net_arch [400, 300]), so a child
spends the same share of a short budget on random warm-up steps, at a cost that fits here. Per
seed s, paired: a parent of `--parent-steps` from scratch, then children of `--child-steps`
from it, the same child seed for each variant:

- ``fresh``: the parent's networks and optimiser states, an empty buffer, learning_starts 10,000
  (what `workers.training` does);
- ``kept``: the same with the parent's buffer copied in, learning_starts 0 (the buffer is full
  enough to train on at once);
- ``fresh, no warm-up``: an empty buffer and learning_starts 0 (the cheaper fix, if the cost is
  the warm-up).

Each model's return is the mean over `--episodes` deterministic episodes on fixed seeds; also
printed: the buffer's size in bytes as SB3 pickles it, and each training's CPU seconds.

    python bench/bench_replay_buffer.py --seeds 0 1 2
"""

from __future__ import annotations

import argparse
import io
import json
import statistics
import time
from copy import deepcopy
from typing import Any

import gymnasium as gym
import numpy as np

import workers  # noqa: F401  (the numeric pin, before torch loads)
from workers.training import single_thread

# isort: split
from stable_baselines3 import TD3
from stable_baselines3.common.noise import NormalActionNoise

ENV_ID = "Pendulum-v1"
EVAL_SEED = 100_000


def build(seed: int, learning_starts: int) -> TD3:
    env = gym.make(ENV_ID)
    n = 1  # Pendulum's one torque
    return TD3(
        "MlpPolicy",
        env,
        gamma=0.98,
        buffer_size=200_000,
        learning_starts=learning_starts,
        action_noise=NormalActionNoise(np.zeros(n), 0.1 * np.ones(n)),
        gradient_steps=1,
        train_freq=1,
        learning_rate=1e-3,
        policy_kwargs={"net_arch": [400, 300]},
        seed=seed,
        device="cpu",
    )


def mean_return(model: TD3, episodes: int) -> float:
    env = gym.make(ENV_ID)
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=EVAL_SEED + i)
        total, done = 0.0, False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    return statistics.fmean(returns)


def buffer_bytes(model: TD3) -> int:
    out = io.BytesIO()
    model.save_replay_buffer(out)
    return len(out.getvalue())


def child(parent: TD3, seed: int, steps: int, *, kept: bool, learning_starts: int) -> TD3:
    model = build(seed, learning_starts)
    # get_parameters' own form (SB3 annotates set_parameters' argument more narrowly).
    model.set_parameters(parent.get_parameters(), exact_match=True, device="cpu")  # type: ignore[arg-type]
    if kept:
        model.replay_buffer = deepcopy(parent.replay_buffer)
    model.learn(steps)
    return model


def one_seed(seed: int, args: argparse.Namespace) -> dict[str, Any]:
    row: dict[str, Any] = {"seed": seed}
    t = time.process_time()
    parent = build(seed, 10_000)
    parent.learn(args.parent_steps)
    row["parent_cpu_s"] = time.process_time() - t
    row["parent"] = mean_return(parent, args.episodes)
    row["buffer_bytes"] = buffer_bytes(parent)
    variants = {"fresh": (False, 10_000), "kept": (True, 0), "fresh, no warm-up": (False, 0)}
    for name, (kept, starts) in variants.items():
        t = time.process_time()
        model = child(parent, seed + 1_000, args.child_steps, kept=kept, learning_starts=starts)
        row[f"{name} cpu_s"] = time.process_time() - t
        row[name] = mean_return(model, args.episodes)
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--parent-steps", type=int, default=15_000)
    parser.add_argument("--child-steps", type=int, default=20_000)
    parser.add_argument("--episodes", type=int, default=20)
    args = parser.parse_args()
    with single_thread():
        for seed in args.seeds:
            print(json.dumps(one_seed(seed, args)), flush=True)


if __name__ == "__main__":
    main()

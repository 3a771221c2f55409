"""What a warm-started TD3 child gains from its parent's replay buffer, against the fresh buffer
that the project gives it (docs/DESIGN-NOTES.md, "Warm start of an off-policy learner").

On `--env-id` (Pendulum-v1 by default, a cheap proxy: its rl-baselines3-zoo TD3 entry has
BipedalWalker-v3's settings), with those settings (gamma 0.98, buffer 200,000, learning_starts
10,000, normal action noise 0.1, train_freq 1, gradient_steps 1, learning rate 1e-3, net_arch
[400, 300]). Per seed s, paired: a parent of `--parent-steps` from scratch, then children of
`--child-steps` from it, the same child seed for each variant:

- ``fresh``: the parent's networks and optimiser states, an empty buffer, learning_starts 10,000
  (what `workers.training` does);
- ``kept``: the same with the parent's buffer copied in, learning_starts 0 (the buffer is full
  enough to train on at once);
- ``fresh, no warm-up``: an empty buffer and learning_starts 0 (the cheaper fix, if the cost is
  the warm-up).

Each model's return is the mean over `--episodes` deterministic episodes on fixed seeds; also
printed: the buffer's size in bytes as SB3 pickles it, and each training's CPU seconds.

    python bench/bench_replay_buffer.py --seeds 0 1 2
    python bench/bench_replay_buffer.py --env-id BipedalWalker-v3 --parent-steps 30000 \
        --child-steps 20000 --variants fresh kept --seeds 0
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

EVAL_SEED = 100_000
VARIANTS = {"fresh": (False, 10_000), "kept": (True, 0), "fresh, no warm-up": (False, 0)}
"""Each child's (parent's buffer copied in, learning_starts)."""


def build(env_id: str, seed: int, learning_starts: int) -> TD3:
    env = gym.make(env_id)
    n = int(np.prod(env.action_space.shape or (1,)))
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


def mean_return(model: TD3, env_id: str, episodes: int) -> float:
    env = gym.make(env_id)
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


def child(
    parent: TD3, env_id: str, seed: int, steps: int, *, kept: bool, learning_starts: int
) -> TD3:
    model = build(env_id, seed, learning_starts)
    # get_parameters' own form (SB3 annotates set_parameters' argument more narrowly).
    model.set_parameters(parent.get_parameters(), exact_match=True, device="cpu")  # type: ignore[arg-type]
    if kept:
        model.replay_buffer = deepcopy(parent.replay_buffer)
    model.learn(steps)
    return model


def one_seed(seed: int, args: argparse.Namespace) -> dict[str, Any]:
    row: dict[str, Any] = {"env_id": args.env_id, "seed": seed}
    t = time.process_time()
    parent = build(args.env_id, seed, 10_000)
    parent.learn(args.parent_steps)
    row["parent_cpu_s"] = time.process_time() - t
    row["parent"] = mean_return(parent, args.env_id, args.episodes)
    row["buffer_bytes"] = buffer_bytes(parent)
    for name in args.variants:
        kept, starts = VARIANTS[name]
        t = time.process_time()
        model = child(
            parent, args.env_id, seed + 1_000, args.child_steps, kept=kept, learning_starts=starts
        )
        row[f"{name} cpu_s"] = time.process_time() - t
        row[name] = mean_return(model, args.env_id, args.episodes)
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env-id", default="Pendulum-v1")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--parent-steps", type=int, default=15_000)
    parser.add_argument("--child-steps", type=int, default=20_000)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS))
    args = parser.parse_args()
    with single_thread():
        for seed in args.seeds:
            print(json.dumps(one_seed(seed, args)), flush=True)


if __name__ == "__main__":
    main()

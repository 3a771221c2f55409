"""PPO settings on BipedalWalker-v3 at a fixed budget: which learns to walk on one core?

rl-baselines3-zoo's PPO entry (32 envs x 2048 steps per rollout) updates 4 times in 250,000
steps; the presets need walkers within a few hundred thousand steps. Each setting trains once
(seed 1, through `workers.training.train`) and is evaluated on 5 common seeds (100 to 104).

    python bench/bench_ppo_settings.py A 250000 &   # zoo with 4 envs
    python bench/bench_ppo_settings.py B 250000 &   # 8 envs x 256 steps, gamma 0.99, clip 0.2
"""

from __future__ import annotations

import sys
import time

import numpy as np

from workers.training import TrainSpec, evaluate, train

SETTINGS = {
    "zoo": {},
    "A": {"n_envs": 4},
    "B": {"n_envs": 8, "n_steps": 256, "gamma": 0.99, "clip_range": 0.2},
}


def main() -> None:
    name, steps = sys.argv[1], int(sys.argv[2])
    start = time.time()
    spec = TrainSpec(
        env_id="BipedalWalker-v3", weights={}, seed=1, timesteps=steps, hyperparams=SETTINGS[name]
    )
    out = train(spec)
    episodes = evaluate(out.model, "BipedalWalker-v3", [100, 101, 102, 103, 104])
    mean = {c: float(np.mean([e.costs[c] for e in episodes])) for c in episodes[0].costs}
    print(
        f"{name} {SETTINGS[name]}: {steps} steps in {time.time() - start:.0f} s, "
        f"return {np.mean([e.env_return for e in episodes]):.1f}, "
        f"progress cost {mean['progress']:.1f}, torque cost {mean['torque']:.1f}, "
        f"outcomes {[e.outcome for e in episodes]}"
    )


if __name__ == "__main__":
    main()

"""Plain PPO on BipedalWalker-v3's own reward, evaluated as it trains: the baseline of RESULTS.md.

The MinSub runs are compared with one PPO training on the default reward (all weights 1) that is
given the run's whole environment-step budget (novices + every candidate). This trains once with
the quick preset's PPO settings and, every `--every` timesteps, evaluates the policy on the common
evaluation seeds of a quick run with run seed `--seed` (`eval_seeds(seed, 5)`) with the same
`evaluate` a run uses, so its numbers stand beside that run's learners directly.

    python bench/plain_ppo.py --timesteps 1609728 --every 102400 --out docs/data/plain_ppo.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

import workers  # noqa: F401  (the numeric pin, before stable-baselines3 loads torch)

# isort: split
from stable_baselines3.common.callbacks import CallbackList

from orchestrator.loading import build_config
from orchestrator.seeding import eval_seeds
from workers.callbacks import EveryTimesteps
from workers.model_bytes import dump_model
from workers.training import TrainSpec, artifact_meta, build_model, evaluate, single_thread


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--timesteps", type=int, default=1_609_728)
    parser.add_argument("--every", type=int, default=102_400)
    parser.add_argument(
        "--seed",
        type=int,
        default=0,
        help="the training's seed; evaluation on the common seeds of a run with this run seed",
    )
    parser.add_argument("--out", type=Path, default=Path("plain_ppo.json"))
    args = parser.parse_args()

    config = build_config(preset="quick")
    seeds = eval_seeds(args.seed, config.eval_episodes)
    spec = TrainSpec(
        env_id=config.env_id,
        weights={},
        seed=args.seed,
        timesteps=args.timesteps,
        hyperparams=dict(config.hyperparams),
    )
    points: list[dict[str, object]] = []
    start = time.perf_counter()

    with single_thread():
        built = build_model(spec)

        def checkpoint(done: int) -> None:
            data = dump_model(
                built.model, built.vecnorm, meta=artifact_meta(spec, built.hyperparams, done)
            )
            episodes = evaluate(data, config.env_id, seeds)
            costs = {c: float(np.mean([e.costs[c] for e in episodes])) for c in episodes[0].costs}
            point = {
                "timesteps": done,
                "wall_s": round(time.perf_counter() - start, 1),
                "return_mean": float(np.mean([e.env_return for e in episodes])),
                "return_std": float(np.std([e.env_return for e in episodes])),
                "outcomes": [e.outcome for e in episodes],
                "lengths": [e.length for e in episodes],
                "costs": costs,
                "episode_costs": [dict(e.costs) for e in episodes],
            }
            points.append(point)
            print(
                f"{done:>9} steps {point['wall_s']:>7.0f} s  return {point['return_mean']:7.1f}"
                f"  {point['outcomes']}",
                flush=True,
            )
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps({"spec": spec_json(spec), "points": points}, indent=1))

        try:
            built.model.learn(
                args.timesteps,
                callback=CallbackList([EveryTimesteps(args.every, checkpoint)]),
            )
            if not points or points[-1]["timesteps"] != built.model.num_timesteps:
                checkpoint(int(built.model.num_timesteps))
        finally:
            built.venv.close()


def spec_json(spec: TrainSpec) -> dict[str, object]:
    return {
        "env_id": spec.env_id,
        "seed": spec.seed,
        "timesteps": spec.timesteps,
        "hyperparams": dict(spec.hyperparams),
        "weights": dict(spec.weights),
    }


if __name__ == "__main__":
    main()

"""Training throughput: `workers.training.train` against a plain stable-baselines3 script.

Both train PPO on BipedalWalker-v3 with the same hyperparameters (rl-baselines3-zoo's, from
`workers.hyperparams`) and the same number of envs (a DummyVecEnv, VecNormalize), torch on one
thread, on CPU. The plain script uses `gymnasium.make` directly; `train` goes through
`workers.envs.make` (reward components), `WeightedReward`, the progress callback, and writes and
hashes the model artifact. Each run is a fresh subprocess; the two kinds alternate (plain, train,
plain, train, ...) so that drifts in machine load hit both alike. Reported: steps per second of
each run (wall time of build + learn + save), medians, and the ratio of the medians.

    python bench/bench_train.py --timesteps 65536 --repeats 5 --png docs/img/bench_train.png
"""

from __future__ import annotations

import argparse
import io
import json
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

ENV_ID = "BipedalWalker-v3"


def run_plain(timesteps: int, seed: int) -> float:
    """A plain SB3 script: the wall time of build + learn + save."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from workers.hyperparams import normalize_kwargs, resolve, sb3_kwargs

    torch.set_num_threads(1)
    hp = resolve("ppo", ENV_ID, {})
    t0 = time.perf_counter()
    venv = make_vec_env(ENV_ID, n_envs=hp["n_envs"], seed=seed, vec_env_cls=DummyVecEnv)
    venv = VecNormalize(venv, **(normalize_kwargs(hp) or {}))
    model = PPO(env=venv, seed=seed, device="cpu", verbose=0, **sb3_kwargs(hp, 4))
    model.learn(timesteps)
    model.save(io.BytesIO())
    return time.perf_counter() - t0


def run_train(timesteps: int, seed: int) -> float:
    """The same through `workers.training.train` (with a progress hook, as the coordinator)."""
    from workers.training import TrainSpec, train

    spec = TrainSpec(ENV_ID, {}, seed=seed, timesteps=timesteps)
    t0 = time.perf_counter()
    train(spec, progress=lambda done, total: None)
    return time.perf_counter() - t0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--timesteps", type=int, default=65536)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--png", default=None, help="write a figure of the runs here")
    p.add_argument("--one", choices=["plain", "train"], help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.one:
        fn = run_plain if args.one == "plain" else run_train
        print(json.dumps({"seconds": fn(args.timesteps, args.seed)}))
        return
    runs: dict[str, list[float]] = {"plain": [], "train": []}
    for i in range(args.repeats):
        for kind in ("plain", "train"):
            cmd = [
                sys.executable,
                __file__,
                "--one",
                kind,
                "--timesteps",
                str(args.timesteps),
                "--seed",
                str(args.seed),
            ]
            out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
            seconds = json.loads(out.strip().splitlines()[-1])["seconds"]
            runs[kind].append(args.timesteps / seconds)
            print(
                f"repeat {i} {kind}: {seconds:.1f} s, {args.timesteps / seconds:.0f} steps/s",
                flush=True,
            )
    med = {k: statistics.median(v) for k, v in runs.items()}
    ratio = med["train"] / med["plain"]
    print(json.dumps({"steps_per_second": runs, "median": med, "ratio": ratio}))
    cmd = "python bench/bench_train.py " + " ".join(sys.argv[1:])
    print()
    print("| | " + " | ".join(f"run {i + 1}" for i in range(args.repeats)) + " | median |")
    print("|---" * (args.repeats + 2) + "|")
    for kind, label in (("plain", "plain SB3 script"), ("train", "`workers.training.train`")):
        cells = " | ".join(f"{x:.0f}" for x in runs[kind])
        print(f"| {label} (steps/s) | {cells} | {med[kind]:.0f} |")
    print(f"\nratio of medians train/plain: {ratio:.3f} ({platform.machine()}, `{cmd}`)")
    if args.png:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 3))
        for j, kind in enumerate(("plain", "train")):
            ax.scatter([j] * len(runs[kind]), runs[kind], alpha=0.6)
            ax.hlines(med[kind], j - 0.2, j + 0.2, color="k")
            ax.annotate(f"median {med[kind]:.0f}", (j + 0.22, med[kind]), va="center")
        ax.set_xticks([0, 1], ["plain SB3", "train()"])
        ax.set_xlim(-0.5, 1.9)
        ax.set_ylabel("timesteps / s")
        ax.set_title(f"PPO BipedalWalker-v3, {args.timesteps} steps; ratio {ratio:.3f}")
        fig.tight_layout()
        Path(args.png).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.png, dpi=100)


if __name__ == "__main__":
    main()
